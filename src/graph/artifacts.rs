//! The files nodes write, written by the engine: every file of a build is
//! staged in one [`Transaction`] (a temporary, renamed over the target when
//! the build commits, so a build replaces all its outputs or none), only
//! when its bytes differ from what is there; under `--locked` nothing is
//! written and a change is only reported.

use std::path::{Path, PathBuf};

use crate::digest::Digest;
use crate::error::{Error, Result};
use crate::io::commit::Transaction;

/// What happened to one output file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Written,
    Unchanged,
    /// `--locked`: the file would change (nothing was written).
    WouldChange,
    /// A file the node wrote before and no longer does, deleted.
    Removed,
}

/// One file a node's write touched.
#[derive(Debug, Clone)]
pub struct Written {
    /// The node's field the file comes from (for error locations).
    pub field: &'static str,
    pub path: PathBuf,
    pub outcome: Outcome,
    /// blake3 of the file's new bytes (of the removed bytes, for `Removed`).
    pub digest: Digest,
}

/// The engine's side of a node's [`super::NodeKind::write`]: paths are
/// relative to the output directory.
pub struct Artifacts<'a> {
    out_dir: &'a Path,
    txn: &'a mut Transaction,
    dry_run: bool,
    /// The field of the file being written, which an error is reported at.
    pub(super) field: &'static str,
    pub(super) written: Vec<Written>,
}

impl<'a> Artifacts<'a> {
    pub(super) fn new(out_dir: &'a Path, txn: &'a mut Transaction, dry_run: bool) -> Self {
        Artifacts {
            out_dir,
            txn,
            dry_run,
            field: "path",
            written: Vec::new(),
        }
    }

    /// Where `rel` lands.
    pub fn target(&self, rel: &Path) -> PathBuf {
        self.out_dir.join(rel)
    }

    /// Reports errors from here on at `field`.
    pub fn at(&mut self, field: &'static str) {
        self.field = field;
    }

    /// Writes the file `rel` (of the node's `field`) by `write`, which gets
    /// a temporary path to write to. `companion` names a file that travels
    /// with a path (a heightmap's sidecar): when `write` made one beside the
    /// temporary, it replaces the target's together with the file.
    pub fn write_with(
        &mut self,
        field: &'static str,
        rel: &Path,
        companion: Option<fn(&Path) -> PathBuf>,
        write: impl FnOnce(&Path) -> Result<()>,
    ) -> Result<()> {
        self.field = field;
        let target = self.out_dir.join(rel);
        let tmp = self.txn.temp(&target)?;
        write(&tmp)?;
        let mut pairs = vec![(tmp.clone(), target.clone())];
        if let Some(c) = companion
            && c(&tmp).exists()
        {
            pairs.push((c(&tmp), c(&target)));
        }
        let new = std::fs::read(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let digest = *blake3::hash(&new).as_bytes();
        let changed = pairs.iter().any(|(t, real)| {
            let a = std::fs::read(t).ok();
            let b = std::fs::read(real).ok();
            a.is_none() || a != b
        });
        let outcome = match (changed, self.dry_run) {
            (false, _) => Outcome::Unchanged,
            (true, true) => Outcome::WouldChange,
            (true, false) => {
                for (t, real) in pairs {
                    self.txn.rename(t, real);
                }
                Outcome::Written
            }
        };
        self.record(field, target, outcome, digest);
        Ok(())
    }

    /// Writes `bytes` as the file `rel` (of the node's `field`).
    pub fn bytes(&mut self, field: &'static str, rel: &Path, bytes: &[u8]) -> Result<()> {
        self.field = field;
        let target = self.out_dir.join(rel);
        crate::io::commit::refuse_directory(&target)?;
        let digest = *blake3::hash(bytes).as_bytes();
        let outcome = if std::fs::read(&target).ok().as_deref() == Some(bytes) {
            Outcome::Unchanged
        } else if self.dry_run {
            Outcome::WouldChange
        } else {
            let tmp = self.txn.temp(&target)?;
            std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
            self.txn.rename(tmp, target.clone());
            Outcome::Written
        };
        self.record(field, target, outcome, digest);
        Ok(())
    }

    /// The bytes of the file `rel` as it is before this build (a manifest
    /// the node wrote last time), if it is a regular file.
    pub fn existing(&self, rel: &Path) -> Option<Vec<u8>> {
        crate::io::read_file(&self.out_dir.join(rel)).ok()
    }

    /// Removes the file `rel` (of `field`) that the node wrote before and
    /// no longer does; anything but a regular file is left alone.
    pub fn remove(&mut self, field: &'static str, rel: &Path) {
        let p = self.out_dir.join(rel);
        if !p.symlink_metadata().is_ok_and(|m| m.is_file()) {
            return;
        }
        let digest = *blake3::hash(&std::fs::read(&p).unwrap_or_default()).as_bytes();
        let outcome = if self.dry_run {
            Outcome::WouldChange
        } else {
            self.txn.remove(p.clone());
            Outcome::Removed
        };
        self.record(field, p, outcome, digest);
    }

    fn record(&mut self, field: &'static str, path: PathBuf, outcome: Outcome, digest: Digest) {
        self.written.push(Written {
            field,
            path,
            outcome,
            digest,
        });
    }
}
