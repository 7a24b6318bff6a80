//! The process-wide store of loaded models. Nodes name a model directory
//! (relative to the graph file); the store loads it once and reloads it when
//! its files change (by digest), so watch-mode rebuilds keep networks warm.
//! The engine hashes the same files into the cache keys of the nodes that
//! use them (`Kind::files`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use crate::error::{Error, Result};
use crate::nets::Model;
use crate::nets::model::{MODEL_FILES, WPLUS_ENCODER_FILE};

type Store = Mutex<HashMap<PathBuf, (Stamp, Arc<Model>)>>;

static STORE: OnceLock<Store> = OnceLock::new();

/// Size and modification time of each model file: a cheap change check.
type Stamp = Vec<Option<(u64, std::time::SystemTime)>>;

fn stamp(dir: &Path) -> Stamp {
    MODEL_FILES
        .iter()
        .map(|f| {
            std::fs::metadata(dir.join(f))
                .ok()
                .and_then(|m| Some((m.len(), m.modified().ok()?)))
        })
        .collect()
}

/// The model in `dir`, loaded once per change of its files.
pub fn get(dir: &Path) -> Result<Arc<Model>> {
    let store = STORE.get_or_init(|| Mutex::new(HashMap::new()));
    let key = dir
        .canonicalize()
        .map_err(|e| Error::model(dir, format!("model directory: {e}")))?;
    let now = stamp(&key);
    if let Some((s, m)) = store
        .lock()
        .map_err(|_| Error::model(dir, "model store poisoned"))?
        .get(&key)
        && *s == now
    {
        return Ok(m.clone());
    }
    let model = Arc::new(Model::load(dir)?);
    store
        .lock()
        .map_err(|_| Error::model(dir, "model store poisoned"))?
        .insert(key, (now, model.clone()));
    Ok(model)
}

/// The model in `dir` as the pipelines take it: its card now, its
/// networks (from the store) when a patch first needs them.
pub fn lazy(
    dir: &Path,
) -> Result<crate::pipeline::Lazy<impl Fn() -> Result<Arc<Model>> + Sync + Send + use<>>> {
    let card = crate::nets::model::read_card(dir)?;
    let dir = dir.to_path_buf();
    Ok(crate::pipeline::Lazy::new(card, move || get(&dir)))
}

/// The files of `dir` whose bytes decide what a node using the model
/// computes: every file of the model's digest (the latents it makes carry that
/// digest). The card and generator must exist; the encoder only for `Encode`
/// (`encoder`), and the encoder of W+ alone only where the card names it
/// (loading the model checks that).
pub fn files(dir: &Path, encoder: bool) -> Vec<PathBuf> {
    MODEL_FILES
        .iter()
        .map(|f| dir.join(f))
        .filter(|p| match p.file_name().and_then(|n| n.to_str()) {
            Some("encoder.safetensors") => encoder || p.exists(),
            Some(WPLUS_ENCODER_FILE) => p.exists(),
            _ => true,
        })
        .collect()
}
