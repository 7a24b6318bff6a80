//! Named tensors of one safetensors file, checked by name and shape, with
//! errors that name the file and the tensor.

use std::cell::RefCell;
use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use crate::error::{Error, Result};

pub(crate) struct Weights {
    path: PathBuf,
    tensors: HashMap<String, Tensor>,
    /// The names asked for, so that [`Weights::check_all_used`] can refuse
    /// tensors the architecture does not have (another model's file).
    used: RefCell<BTreeSet<String>>,
}

impl Weights {
    pub(crate) fn load(path: &Path) -> Result<Self> {
        if !path.exists() {
            return Err(Error::model(path, "file not found"));
        }
        let tensors = candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(|e| Error::model(path, format!("not a readable safetensors file: {e}")))?;
        Ok(Weights {
            path: path.to_path_buf(),
            tensors,
            used: RefCell::new(BTreeSet::new()),
        })
    }

    /// Refuses a file with tensors that nothing asked for: the networks the
    /// card describes read every tensor they have, so an extra one means
    /// weights of another architecture (or a card that does not match).
    pub(crate) fn check_all_used(&self) -> Result<()> {
        let used = self.used.borrow();
        let mut extra: Vec<&String> = self.tensors.keys().filter(|k| !used.contains(*k)).collect();
        if extra.is_empty() {
            return Ok(());
        }
        extra.sort();
        let shown: Vec<&str> = extra.iter().take(3).map(|s| s.as_str()).collect();
        Err(self.error(format!(
            "{} tensor{} the card's architecture does not have ({}{}): weights of another model, \
             or a card that does not match them",
            extra.len(),
            if extra.len() == 1 { "" } else { "s" },
            shown.join(", "),
            if extra.len() > shown.len() {
                ", …"
            } else {
                ""
            }
        )))
    }

    pub(crate) fn error(&self, reason: impl Into<String>) -> Error {
        Error::model(&self.path, reason)
    }

    /// The tensor `name`, which must have `shape`; converted to f32.
    pub(crate) fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        self.used.borrow_mut().insert(name.to_string());
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| self.error(format!("tensor {name} is missing")))?;
        if t.dims() != shape {
            return Err(self.error(format!(
                "tensor {name} has shape {:?}, the card implies {shape:?}",
                t.dims()
            )));
        }
        let t = t
            .to_dtype(DType::F32)
            .and_then(|t| t.contiguous())
            .map_err(|e| self.error(format!("tensor {name}: {e}")))?;
        let finite = t
            .flatten_all()
            .and_then(|f| f.to_vec1::<f32>())
            .map(|v| v.iter().all(|x| x.is_finite()))
            .unwrap_or(false);
        if !finite {
            return Err(self.error(format!("tensor {name} holds values that are not finite")));
        }
        Ok(t)
    }

    /// The shape of tensor `name`, if the file has it.
    pub(crate) fn shape_of(&self, name: &str) -> Option<Vec<usize>> {
        self.tensors.get(name).map(|t| t.dims().to_vec())
    }

    pub(crate) fn flat(&self, t: &Tensor) -> Result<Vec<f32>> {
        t.flatten_all()
            .and_then(|f| f.to_vec1::<f32>())
            .map_err(|e| self.error(e.to_string()))
    }
}
