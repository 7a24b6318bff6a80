//! The patch pipelines as library code: super-resolution on one model
//! ([`super_resolve()`]) and the coarse → fine cascade ([`cascade`]), with
//! their options in [`Options`]. The `SuperResolve` and `Cascade` nodes call
//! them with the engine's per-patch cache; `eval-sr` and `eval-cascade` call
//! them (and their parts: [`stitched`], [`back_project`], [`drain`]) with
//! none ([`NoCache`]). They know nothing of graphs.

pub mod super_resolve;

pub use super_resolve::{DRAINAGE, SeamProbe, back_project, drain, patch_noise_seed, stitched};

use crate::digest::Digest;
use crate::error::Result;
use crate::heightfield::Heightfield;
use crate::nets::{Latent, Model, ModelCard, Noise};

pub use super_resolve::super_resolve;

/// A model as the pipelines use it: its card at once, its networks when a
/// patch is first made (so that a pipeline whose patches are all in the
/// cache only reads the card).
pub trait Networks: Sync {
    fn card(&self) -> &ModelCard;
    /// The networks, loaded on the first call.
    fn model(&self) -> Result<&Model>;
}

impl Networks for Model {
    fn card(&self) -> &ModelCard {
        &self.card
    }
    fn model(&self) -> Result<&Model> {
        Ok(self)
    }
}

/// A model whose networks `load` gives on first use.
pub struct Lazy<F> {
    card: ModelCard,
    load: F,
    model: std::sync::OnceLock<std::sync::Arc<Model>>,
    loading: std::sync::Mutex<()>,
}

impl<F: Fn() -> Result<std::sync::Arc<Model>> + Sync> Lazy<F> {
    pub fn new(card: ModelCard, load: F) -> Self {
        Lazy {
            card,
            load,
            model: Default::default(),
            loading: Default::default(),
        }
    }
}

impl<F: Fn() -> Result<std::sync::Arc<Model>> + Sync + Send> Networks for Lazy<F> {
    fn card(&self) -> &ModelCard {
        &self.card
    }
    fn model(&self) -> Result<&Model> {
        if let Some(m) = self.model.get() {
            return Ok(m);
        }
        // One loads; the patches that ask meanwhile wait for it.
        let _one = self.loading.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(m) = self.model.get() {
            return Ok(m);
        }
        let m = (self.load)()?;
        Ok(self.model.get_or_init(|| m))
    }
}

/// Where a pipeline keeps its patches: patch `index`'s result (patches
/// counted in a fixed order: a stage's row by row) for its input `parts`
/// and the digests `key` (what else decides it: the style, the stage, the
/// patch's place in the noise field), or `make()`'s; `None` for a patch
/// that is another shard's work and not in the cache yet (the pipeline then
/// makes its other patches and ends with [`crate::Error::Deferred`]).
pub trait PatchCache: Sync {
    /// `whole`: the caller needs every patch's value (it stitches them);
    /// otherwise `None` may stand for any patch this process does not make.
    fn patch(
        &self,
        index: usize,
        parts: &[&Heightfield],
        key: &[Digest],
        whole: bool,
        make: &dyn Fn() -> Result<Heightfield>,
    ) -> Result<Option<Heightfield>>;

    /// Says ahead which patches (index, inputs, the digests `key`) the
    /// caller is about to ask for, one by one and with the same `whole`, so
    /// that a remote cache is asked about them all at once. By default
    /// nothing.
    fn prefetch(&self, _patches: &[(usize, Vec<&Heightfield>, Vec<Digest>)], _whole: bool) {}

    /// Whether other processes share the patches out (a shard's cache may
    /// lack theirs): a pipeline then makes its own patches first and looks
    /// for the rest after, so that the shard that finishes last finds
    /// every patch.
    fn sharded(&self) -> bool {
        false
    }

    /// The whole result of one stage (a cascade's coarse stage, stitched
    /// and drained) from `parts` and the digests `key`, or `make()`'s,
    /// kept so that later rounds take it whole (its `patches()` patches
    /// then count as found); `make`'s errors pass through.
    fn stage(
        &self,
        _parts: &[&Heightfield],
        _key: &[Digest],
        _patches: &dyn Fn() -> Result<usize>,
        make: &dyn Fn() -> Result<Heightfield>,
    ) -> Result<Heightfield> {
        make()
    }
}

/// No cache: every patch is made.
pub struct NoCache;

impl PatchCache for NoCache {
    fn patch(
        &self,
        _: usize,
        _: &[&Heightfield],
        _: &[Digest],
        _: bool,
        make: &dyn Fn() -> Result<Heightfield>,
    ) -> Result<Option<Heightfield>> {
        make().map(Some)
    }
}

/// How a pipeline runs.
#[derive(Debug, Clone)]
pub struct Options<'a> {
    /// A latent of the model whose W+ layers from `level` on replace each
    /// patch's (style mixing); its digest belongs in `key`.
    pub style: Option<&'a Latent>,
    /// The first W+ layer taken from `style` (default: half the layers).
    pub level: Option<usize>,
    /// The generator's noise ([`patch_noise_seed`]: one field over the
    /// layout, each patch its window).
    pub noise: Noise,
    /// The drainage stage's strength (0: none).
    pub drainage: f64,
    /// Digests every patch's cache key takes beside the patch itself.
    pub key: Vec<Digest>,
    /// Make the whole terrain once every patch is at hand (false: a shard
    /// makes its patches and ends with [`crate::Error::Deferred`], the
    /// final build assembling them). A cascade's coarse stage always is.
    pub assemble: bool,
}

impl Default for Options<'_> {
    fn default() -> Self {
        Options {
            style: None,
            level: None,
            noise: patch_noise_seed(None),
            drainage: DRAINAGE,
            key: Vec::new(),
            assemble: true,
        }
    }
}

/// What a cascade starts from.
#[derive(Debug, Clone, Copy)]
pub enum Structure<'a> {
    /// A latent of the coarse model: generated (its stored noise maps, or
    /// fresh ones from the seed).
    Latent(&'a Latent, Option<u64>),
    /// A heightfield: super-resolved at the coarse cell size.
    Heightfield(&'a Heightfield),
}

/// The cascade: the coarse model makes `input`'s large-scale structure,
/// then the fine model super-resolves it with `opts` (its style, level,
/// noise and drainage; the coarse stage takes the noise and drainage but
/// no style). The coarse cell size must be a whole multiple of the fine
/// (the caller checks it, naming the models).
pub fn cascade(
    coarse: &dyn Networks,
    fine: &dyn Networks,
    input: Structure<'_>,
    opts: &Options<'_>,
    cache: &dyn PatchCache,
) -> Result<Heightfield> {
    let structure = match input {
        Structure::Latent(l, noise_seed) => {
            let coarse = coarse.model()?;
            coarse.check_latent(l)?;
            // As the Generate node: the stored noise maps unless seeded.
            coarse
                .generate(&[l], noise_seed.map_or(Noise::Const, Noise::Seeded))?
                .remove(0)
        }
        Structure::Heightfield(hf) => {
            let stage = Options {
                style: None,
                level: None,
                key: vec![stage_key(b"coarse")],
                assemble: true,
                ..opts.clone()
            };
            // Stitched and drained once, by the shard that finds every
            // patch: the fine stage's shards and the final build take it
            // whole.
            cache.stage(
                &[hf],
                &stage.key,
                &|| super_resolve::patch_count(coarse, hf),
                &|| super_resolve(coarse, hf, &stage, cache),
            )?
        }
    };
    let mut fine_opts = opts.clone();
    fine_opts.key.insert(0, stage_key(b"fine"));
    super_resolve(fine, &structure, &fine_opts, cache)
}

/// The digest that tells a cascade's two stages' patches apart.
fn stage_key(name: &[u8]) -> Digest {
    let mut h = blake3::Hasher::new();
    h.update(b"styledem-cascade-stage");
    h.update(name);
    *h.finalize().as_bytes()
}
