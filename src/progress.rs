//! Progress of the library's long calls (`eval`, `eval-sr`, `eval-cascade`,
//! `dataset`), reported to whoever asked: the library never prints, the CLI
//! draws the bars. Reporting changes no result.

use std::sync::Arc;

/// A progress callback: `(stage, done, total)`, called as work completes,
/// from any thread. The default reports nowhere.
#[derive(Clone, Default)]
pub struct Progress(Option<Arc<Report>>);

/// What a [`Progress`] calls.
type Report = dyn Fn(&str, u64, u64) + Send + Sync;

impl Progress {
    pub fn new(f: impl Fn(&str, u64, u64) + Send + Sync + 'static) -> Progress {
        Progress(Some(Arc::new(f)))
    }

    /// Reports that `done` of `total` items of `stage` are complete.
    pub fn report(&self, stage: &str, done: u64, total: u64) {
        if let Some(f) = &self.0 {
            f(stage, done, total);
        }
    }
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "Progress(reported)"
        } else {
            "Progress(none)"
        })
    }
}
