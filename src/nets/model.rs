//! A model directory: `card.ron`, `generator.safetensors`, optionally
//! `encoder.safetensors` and, where the card says so,
//! `encoder-wplus.safetensors` (an encoder for W+ alone), and
//! `golden.safetensors` (the trainer's outputs for fixed inputs, which
//! each network is checked against as it loads, as the parity tests check
//! them). The main encoder loads when first used: W+-only encodings take
//! the encoder of W+ alone where there is one. The digest covers every file
//! the networks read, so latents and cache keys name the exact weights.

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use super::card::ModelCard;
use super::encoder::Encoder;
use super::generator::{Generator, Noise};
use super::latent::{Feature, Latent};
use super::ops::Backend;
use super::refine::{self, Refine};
use super::rng::normal_vec;
use super::weights::Weights;
use crate::digest::Digest;
use crate::error::{Error, Result};
use crate::heightfield::Heightfield;

/// The files of a model directory that define its networks, in digest order.
pub const MODEL_FILES: &[&str] = &[
    "card.ron",
    "generator.safetensors",
    "encoder.safetensors",
    WPLUS_ENCODER_FILE,
];

/// The trainer's outputs for fixed inputs, which each network is checked
/// against as it loads ([`Model::load`], [`Model::encoder`]).
pub const GOLDEN_FILE: &str = "golden.safetensors";

/// The largest difference from the golden outputs a model may show (on
/// normalised heights and latents; the parity tests hold both backends to
/// 1e-4).
const GOLDEN_TOLERANCE: f32 = 1e-3;

/// The encoder of W+ alone (the card's `wplus_encoder`). Hashed into the
/// digest only when present, so that the digests of models without one are
/// those they had before it existed.
pub const WPLUS_ENCODER_FILE: &str = "encoder-wplus.safetensors";

/// A loaded model.
pub struct Model {
    pub dir: PathBuf,
    pub card: ModelCard,
    /// blake3 over the card and weight files (absent files hash as empty).
    pub digest: Digest,
    pub generator: Generator,
    /// The main encoder (`encoder.safetensors`), loaded and checked the
    /// first time it is used ([`Model::encoder`]): W+-only encodings (every
    /// patch of SuperResolve and Cascade) use the encoder of W+ alone where
    /// the model has one, and need not pay for it.
    encoder: std::sync::OnceLock<Option<Encoder>>,
    /// Held while the main encoder loads, so that it loads once.
    encoder_loading: std::sync::Mutex<()>,
    /// Whether the directory has `encoder.safetensors`.
    has_encoder: bool,
    /// The backend the networks run on ([`Model::set_backend`]), for the
    /// encoder loaded later.
    backend: Option<Backend>,
    /// The encoder of W+ alone (`encoder-wplus.safetensors`), if the model
    /// has one: W+-only encodings use it instead of `encoder`'s W+ path.
    pub wplus_encoder: Option<Encoder>,
}

fn net_error(dir: &Path, what: &str, e: candle_core::Error) -> Error {
    Error::model(dir, format!("{what}: {e}"))
}

/// A model directory's card (`card.ron`), checked, without its networks.
pub fn read_card(dir: &Path) -> Result<ModelCard> {
    if !dir.is_dir() {
        return Err(Error::model(dir, "model directory not found"));
    }
    let card_path = dir.join("card.ron");
    let text = std::fs::read_to_string(&card_path).map_err(|e| Error::io(&card_path, e))?;
    let card: ModelCard = ron::from_str(&text).map_err(|e| {
        Error::model(
            &card_path,
            format!(
                "line {}, column {}: {}",
                e.span.start.line, e.span.start.col, e.code
            ),
        )
    })?;
    card.check().map_err(|e| Error::model(&card_path, e))?;
    Ok(card)
}

impl Model {
    /// Loads and checks a model directory.
    pub fn load(dir: &Path) -> Result<Model> {
        if !dir.is_dir() {
            return Err(Error::model(dir, "model directory not found"));
        }
        let card_path = dir.join("card.ron");
        let card = read_card(dir)?;
        let mut hasher = blake3::Hasher::new();
        for f in MODEL_FILES {
            let p = dir.join(f);
            hasher.update(f.as_bytes());
            match crate::io::read_file(&p) {
                Ok(bytes) => {
                    hasher.update(&(bytes.len() as u64).to_le_bytes());
                    hasher.update(&bytes);
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    if *f != WPLUS_ENCODER_FILE {
                        hasher.update(&u64::MAX.to_le_bytes());
                    }
                }
                Err(e) => return Err(Error::io(&p, e)),
            }
        }
        let gw = Weights::load(&dir.join("generator.safetensors"))?;
        let generator = Generator::load(&card, &gw)?;
        gw.check_all_used()?;
        drop(gw);
        let has_encoder = dir.join("encoder.safetensors").exists();
        if has_encoder && card.encoder_channels.is_empty() {
            return Err(Error::model(
                &card_path,
                "the directory has encoder.safetensors but the card lists no encoder_channels",
            ));
        }
        let wplus_path = dir.join(WPLUS_ENCODER_FILE);
        let wplus_encoder = match (card.wplus_encoder, wplus_path.exists()) {
            (true, true) => {
                if !has_encoder {
                    return Err(Error::model(
                        dir,
                        "the directory has encoder-wplus.safetensors but no encoder.safetensors",
                    ));
                }
                // The same architecture as the main encoder, without a head.
                let plain = ModelCard {
                    encoder_feature_res: 0,
                    encoder_feature_residual: false,
                    ..card.clone()
                };
                let ww = Weights::load(&wplus_path)?;
                let e = Encoder::load(&plain, &ww)?;
                ww.check_all_used()?;
                Some(e)
            }
            (true, false) => {
                return Err(Error::model(
                    &wplus_path,
                    "the card sets wplus_encoder but the file is missing",
                ));
            }
            (false, true) => {
                return Err(Error::model(
                    &card_path,
                    "the directory has encoder-wplus.safetensors but the card does not set wplus_encoder",
                ));
            }
            (false, false) => None,
        };
        let model = Model {
            dir: dir.to_path_buf(),
            card,
            digest: *hasher.finalize().as_bytes(),
            generator,
            encoder: std::sync::OnceLock::new(),
            encoder_loading: std::sync::Mutex::new(()),
            has_encoder,
            backend: None,
            wplus_encoder,
        };
        model.verify_golden(None)?;
        Ok(model)
    }

    /// Whether the model has a main encoder (`encoder.safetensors`).
    pub fn has_encoder(&self) -> bool {
        self.has_encoder
    }

    /// The main encoder, loaded and checked against `golden.safetensors`
    /// the first time it is asked for (a load that fails is tried again at
    /// the next call); `None` where the model has none.
    pub fn encoder(&self) -> Result<Option<&Encoder>> {
        if let Some(e) = self.encoder.get() {
            return Ok(e.as_ref());
        }
        let _loading = self
            .encoder_loading
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if let Some(e) = self.encoder.get() {
            return Ok(e.as_ref());
        }
        let loaded = if self.has_encoder {
            let ew = Weights::load(&self.dir.join("encoder.safetensors"))?;
            let mut e = Encoder::load(&self.card, &ew)?;
            ew.check_all_used()?;
            if let Some(b) = self.backend {
                e.set_backend(b);
            }
            self.verify_golden(Some(&e))?;
            Some(e)
        } else {
            None
        };
        Ok(self.encoder.get_or_init(|| loaded).as_ref())
    }

    /// Checks the networks against `golden.safetensors`, where the model has
    /// one: the trainer's outputs for fixed inputs (mapping, synthesis,
    /// encoders). Weights that load, with the right names, shapes and finite
    /// values, can still be wrong (a flipped byte, a file of another run);
    /// they then compute something else, and are refused. Costs one forward
    /// pass of the golden batch's first item through each network (a
    /// damaged or foreign weight changes every item; `tests/integration/nets.rs`
    /// checks whole batches), which every process that loads the network
    /// pays. `encoder`: the main encoder alone, as it is loaded; `None`:
    /// the networks loaded with the model (the generator, the encoder of W+
    /// alone).
    fn verify_golden(&self, encoder: Option<&Encoder>) -> Result<()> {
        let path = self.dir.join(GOLDEN_FILE);
        if !path.exists() {
            return Ok(());
        }
        let golden = Weights::load(&path)?;
        // A tensor's first item along its batch axis, as a batch of one.
        let all = |name: &str| -> Result<Option<(Vec<f32>, Vec<usize>)>> {
            match golden.shape_of(name) {
                Some(mut shape) => {
                    let t = golden.get(name, &shape)?;
                    let mut v = golden.flat(&t)?;
                    if let Some(n) = shape.first_mut().filter(|n| **n > 1) {
                        v.truncate(v.len() / *n);
                        *n = 1;
                    }
                    Ok(Some((v, shape)))
                }
                None => Ok(None),
            }
        };
        let differs = |what: &str, got: &[f32], want: &[f32]| -> Result<()> {
            let d = if got.len() == want.len() {
                got.iter()
                    .zip(want)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max)
            } else {
                f32::INFINITY
            };
            if d.is_finite() && d <= GOLDEN_TOLERANCE {
                Ok(())
            } else {
                Err(Error::model(
                    &self.dir,
                    format!(
                        "the {what} does not reproduce {GOLDEN_FILE} (off by {d:.3e}, at most \
                         {GOLDEN_TOLERANCE:e} allowed): its weights are damaged or are not the \
                         ones this golden file was made with"
                    ),
                ))
            }
        };
        if let Some(enc) = encoder {
            if let (Some((x, shape)), Some((want, _))) = (all("encoder_in")?, all("encoder_out")?) {
                let n = shape.first().copied().unwrap_or(0);
                let (got, _) = self.run_encoder(enc, &x, n, true)?;
                differs("encoder", &got, &want)?;
            }
            return Ok(());
        }
        let g = &self.generator;
        if let (Some((z, zs)), Some((w, _))) = (all("z")?, all("w")?) {
            let c = all("c")?.map(|c| c.0);
            let run = || -> candle_core::Result<Vec<f32>> {
                let z = Tensor::from_vec(z.clone(), zs.as_slice(), &Device::Cpu)?;
                g.mapping(&z, c.as_deref(), 1.0)?
                    .flatten_all()?
                    .to_vec1::<f32>()
            };
            let got = run().map_err(|e| self.err("mapping", e))?;
            differs("generator's mapping", &got, &w)?;
        }
        if let (Some((ws, shape)), Some((img, _))) = (all("ws_mixed")?, all("img_mixed")?) {
            let got = self.synthesize(&ws, shape.first().copied().unwrap_or(0), Noise::Const)?;
            differs("generator's synthesis", &got, &img)?;
        }
        if let (Some(w), Some((x, shape)), Some((want, _))) = (
            &self.wplus_encoder,
            all("encoder_in")?,
            all("wplus_encoder_out")?,
        ) {
            let n = shape.first().copied().unwrap_or(0);
            let (got, _) = self.run_encoder(w, &x, n, false)?;
            differs("encoder of W+ alone", &got, &want)?;
        }
        Ok(())
    }

    /// Runs the hot layers of every network on `backend` (the main encoder
    /// too, when it is loaded later).
    pub fn set_backend(&mut self, backend: Backend) {
        self.backend = Some(backend);
        self.generator.set_backend(backend);
        let main = self.encoder.get_mut().and_then(Option::as_mut);
        for e in [main, self.wplus_encoder.as_mut()].into_iter().flatten() {
            e.set_backend(backend);
        }
    }

    fn err(&self, what: &str, e: candle_core::Error) -> Error {
        net_error(&self.dir, what, e)
    }

    /// The latent of `seed`: z drawn from the seed, mapped to w (by a
    /// model conditioned on relief, for the relief of `range`), truncated by
    /// `psi` towards w_avg, repeated over every W+ layer.
    pub fn sample(&self, seed: u64, psi: f32, range: (f32, f32)) -> Result<Latent> {
        let g = &self.generator;
        let z = normal_vec(seed, 0, g.z_dim);
        let c = self.card.relief_condition(range);
        let run = || -> candle_core::Result<Vec<f32>> {
            let z = Tensor::from_vec(z, (1, g.z_dim), &Device::Cpu)?;
            g.mapping(&z, c.as_ref().map(std::slice::from_ref), psi)?
                .flatten_all()?
                .to_vec1::<f32>()
        };
        let w = run().map_err(|e| self.err("mapping", e))?;
        let ws = (0..g.num_ws).flat_map(|_| w.iter().copied()).collect();
        Ok(Latent {
            model: self.digest,
            num_ws: g.num_ws,
            w_dim: g.w_dim,
            ws,
            range,
            georef: None,
            feature: None,
        })
    }

    /// W+ for a batch: `ws` is `[n, num_ws, w_dim]` flat; returns `[n, res, res]`
    /// normalised heights.
    pub fn synthesize(&self, ws: &[f32], n: usize, noise: Noise) -> Result<Vec<f32>> {
        self.synthesize_with(ws, &vec![None; n], noise)
    }

    /// [`Self::synthesize`] with each sample's feature correction, if any
    /// (`features` has one entry per sample).
    pub fn synthesize_with(
        &self,
        ws: &[f32],
        features: &[Option<&Feature>],
        noise: Noise,
    ) -> Result<Vec<f32>> {
        let g = &self.generator;
        let n = features.len();
        let run = || -> candle_core::Result<Vec<f32>> {
            let t = Tensor::from_vec(ws.to_vec(), (n, g.num_ws, g.w_dim), &Device::Cpu)?;
            let f = feature_tensors(features)?;
            g.synthesis_with(&t, f.as_ref().map(|(x, i)| (x, i)), noise, g.backend())?
                .flatten_all()?
                .to_vec1::<f32>()
        };
        run().map_err(|e| self.err("synthesis", e))
    }

    /// Normalised heights `[n, res, res]` → W+ `[n, num_ws, w_dim]` alone:
    /// by the encoder of W+ alone if the model has one, else by the main
    /// encoder's W+ path (its feature head, if any, is not run).
    pub fn encode_normalised(&self, x: &[f32], n: usize) -> Result<Vec<f32>> {
        Ok(self.encode_normalised_with(x, n, false)?.0)
    }

    /// Normalised heights `[n, res, res]` → W+ `[n, num_ws, w_dim]` and,
    /// from an encoder with a feature head, each sample's feature correction.
    pub fn encode_normalised_full(
        &self,
        x: &[f32],
        n: usize,
    ) -> Result<(Vec<f32>, Option<Vec<Feature>>)> {
        self.encode_normalised_with(x, n, true)
    }

    fn encode_normalised_with(
        &self,
        x: &[f32],
        n: usize,
        head: bool,
    ) -> Result<(Vec<f32>, Option<Vec<Feature>>)> {
        let enc = match &self.wplus_encoder {
            Some(w) if !head => w,
            _ => self.encoder()?.ok_or_else(|| {
                Error::model(&self.dir, "this model has no encoder (encoder.safetensors)")
            })?,
        };
        self.run_encoder(enc, x, n, head)
    }

    /// Runs `enc` (one of the model's encoders) on normalised heights.
    fn run_encoder(
        &self,
        enc: &Encoder,
        x: &[f32],
        n: usize,
        head: bool,
    ) -> Result<(Vec<f32>, Option<Vec<Feature>>)> {
        let r = self.card.resolution;
        let run = || -> candle_core::Result<(Vec<f32>, Option<Vec<Feature>>)> {
            let t = Tensor::from_vec(x.to_vec(), (n, 1, r, r), &Device::Cpu)?;
            let (ws, feature) = if !head {
                (enc.forward(&t)?, None)
            } else if enc.residual_head() {
                let g = &self.generator;
                enc.forward_full_with(&t, &|ws: &Tensor| {
                    g.synthesis_with(ws, None, Noise::Const, g.backend())
                })?
            } else {
                enc.forward_full(&t)?
            };
            let ws = ws.flatten_all()?.to_vec1::<f32>()?;
            let feature = match feature {
                None => None,
                Some((dx, dimg)) => {
                    let (_, channels, res, _) = dx.dims4()?;
                    let xs = dx.flatten_all()?.to_vec1::<f32>()?;
                    let imgs = dimg.flatten_all()?.to_vec1::<f32>()?;
                    Some(
                        xs.chunks_exact(channels * res * res)
                            .zip(imgs.chunks_exact(res * res))
                            .map(|(x, img)| Feature {
                                res,
                                channels,
                                x: x.to_vec(),
                                img: img.to_vec(),
                            })
                            .collect(),
                    )
                }
            };
            Ok((ws, feature))
        };
        run().map_err(|e| self.err("encoder", e))
    }

    /// Encodes heightfields of exactly the model's size: each is normalised by
    /// its own range (kept in its latent, so Generate can restore metres),
    /// then, with `refine.steps` > 0, refines each latent by gradient descent
    /// through the generator (with its stored noise, as Generate uses).
    /// From an encoder with a feature head, each latent carries the head's
    /// correction (see [`Feature`]).
    pub fn encode(&self, inputs: &[&Heightfield], refine: Refine) -> Result<Vec<Latent>> {
        self.encode_with(inputs, refine, true)
    }

    /// As [`Self::encode`], to W+ alone, by the encoder of W+ alone where
    /// the model has one: no feature head runs and the latents carry no
    /// correction (SuperResolve restores each patch's large-scale shape from
    /// its input instead).
    pub fn encode_w_plus(&self, inputs: &[&Heightfield], refine: Refine) -> Result<Vec<Latent>> {
        self.encode_with(inputs, refine, false)
    }

    fn encode_with(
        &self,
        inputs: &[&Heightfield],
        refine: Refine,
        head: bool,
    ) -> Result<Vec<Latent>> {
        let r = self.card.resolution;
        let mut x = Vec::with_capacity(inputs.len() * r * r);
        let mut ranges = Vec::with_capacity(inputs.len());
        for hf in inputs {
            if hf.width() != r || hf.height() != r {
                return Err(Error::parameter(format!(
                    "the input is {}×{} cells; model {} encodes {r}×{r} patches (Resample or Tile it first)",
                    hf.width(),
                    hf.height(),
                    self.card.name
                )));
            }
            if hf.void_count() > 0 {
                return Err(Error::parameter(format!(
                    "the input has {} void cells; fill them first (FillVoids)",
                    hf.void_count()
                )));
            }
            let (lo, hi) = min_max(hf.data());
            ranges.push((lo, hi));
            x.extend(normalise(hf.data(), lo, hi));
        }
        let n = inputs.len();
        let (ws, features) = self.encode_normalised_with(&x, n, head)?;
        let mut features: Vec<Option<Feature>> = match features {
            Some(f) => f.into_iter().map(Some).collect(),
            None => vec![None; n],
        };
        // W+ is refined through the generator with the correction; the
        // correction stays as the encoder predicted it unless
        // `refine.feature_lr` > 0, when it is refined with W+.
        let ws = if refine.steps == 0 {
            ws
        } else {
            let refs: Vec<Option<&Feature>> = features.iter().map(Option::as_ref).collect();
            let run = || -> candle_core::Result<refine::Refined> {
                let f = feature_tensors(&refs)?;
                refine::refine(
                    &self.generator,
                    &ws,
                    &x,
                    n,
                    f.as_ref().map(|(x, i)| (x, i)),
                    Noise::Const,
                    refine,
                )
            };
            let refined = run().map_err(|e| self.err("refining the encoded latent", e))?;
            if let Some((dx, dimg)) = refined.feature {
                let mut store = || -> candle_core::Result<()> {
                    let dx = dx.flatten_from(1)?.to_vec2::<f32>()?;
                    let dimg = dimg.flatten_from(1)?.to_vec2::<f32>()?;
                    for ((f, x), img) in features.iter_mut().zip(dx).zip(dimg) {
                        if let Some(f) = f {
                            f.x = x;
                            f.img = img;
                        }
                    }
                    Ok(())
                };
                store().map_err(|e| self.err("refining the encoded latent", e))?;
            }
            refined.ws
        };
        let per = self.card.num_ws * self.card.w_dim;
        Ok(ws
            .chunks_exact(per)
            .zip(ranges)
            .zip(inputs)
            .zip(features)
            .map(|(((w, range), hf), feature)| Latent {
                model: self.digest,
                num_ws: self.card.num_ws,
                w_dim: self.card.w_dim,
                ws: w.to_vec(),
                range,
                georef: hf.georef().cloned(),
                feature,
            })
            .collect())
    }

    /// Generates each latent's terrain in metres at the model's cell size,
    /// with the latent's range and georeferencing (its origin kept, cells at
    /// the model's size).
    pub fn generate(&self, latents: &[&Latent], noise: Noise) -> Result<Vec<Heightfield>> {
        let r = self.card.resolution;
        let mut ws = Vec::with_capacity(latents.len() * self.card.num_ws * self.card.w_dim);
        for l in latents {
            self.check_latent(l)?;
            ws.extend_from_slice(&l.ws);
        }
        let features: Vec<Option<&Feature>> = latents.iter().map(|l| l.feature.as_ref()).collect();
        let img = self.synthesize_with(&ws, &features, noise)?;
        let cell = self.card.cell_size_m;
        img.chunks_exact(r * r)
            .zip(latents)
            .map(|(x, l)| {
                let (lo, hi) = l.range;
                let data = x
                    .iter()
                    .map(|&v| lo + (v + 1.0) * 0.5 * (hi - lo))
                    .collect();
                let georef = l.georef.as_ref().map(|g| {
                    let mut g = g.clone();
                    let sx = g.transform[1].signum();
                    let sy = g.transform[5].signum();
                    if !g.is_geographic() {
                        g.transform[1] = sx * cell;
                        g.transform[5] = sy * cell;
                    }
                    g
                });
                Ok(Heightfield::new(r, r, data, cell)?.with_georef(georef))
            })
            .collect()
    }

    /// Errors unless `latent` was made with this model.
    pub fn check_latent(&self, latent: &Latent) -> Result<()> {
        if latent.model != self.digest
            || latent.num_ws != self.card.num_ws
            || latent.w_dim != self.card.w_dim
        {
            return Err(Error::parameter(format!(
                "the latent was made with another model ({}…), not {} ({}…)",
                &crate::digest::hex(&latent.model)[..12],
                self.card.name,
                &crate::digest::hex(&self.digest)[..12]
            )));
        }
        if let Some(f) = &latent.feature {
            let fits = self.card.feature_shape() == Some((f.res, f.channels))
                && f.x.len() == f.channels * f.res * f.res
                && f.img.len() == f.res * f.res;
            if !fits {
                return Err(Error::parameter(format!(
                    "the latent's feature correction ({} channels at {}²) does not fit model {}",
                    f.channels, f.res, self.card.name
                )));
            }
        }
        Ok(())
    }
}

/// The feature corrections of a batch as tensors `(dx [n, C, R, R], dimg [n,
/// 1, R, R])`: `None` when no sample has one, zeros for a sample without
/// one in a batch with some.
fn feature_tensors(features: &[Option<&Feature>]) -> candle_core::Result<Option<(Tensor, Tensor)>> {
    let Some(first) = features.iter().flatten().next() else {
        return Ok(None);
    };
    let (res, channels, n) = (first.res, first.channels, features.len());
    let zeros = Feature::zeros(res, channels);
    let mut xs = Vec::with_capacity(n * channels * res * res);
    let mut imgs = Vec::with_capacity(n * res * res);
    for f in features {
        let f = f.unwrap_or(&zeros);
        if (f.res, f.channels) != (res, channels) {
            candle_core::bail!("the batch's feature corrections differ in shape");
        }
        xs.extend_from_slice(&f.x);
        imgs.extend_from_slice(&f.img);
    }
    Ok(Some((
        Tensor::from_vec(xs, (n, channels, res, res), &Device::Cpu)?,
        Tensor::from_vec(imgs, (n, 1, res, res), &Device::Cpu)?,
    )))
}

fn min_max(v: &[f32]) -> (f32, f32) {
    v.iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        })
}

/// `lo..hi` → −1..1, as the trainer normalises (a span below 1e−6 counts as 1e−6).
pub fn normalise(v: &[f32], lo: f32, hi: f32) -> impl Iterator<Item = f32> + '_ {
    let span = (hi - lo).max(1e-6);
    v.iter().map(move |&x| (x - lo) / span * 2.0 - 1.0)
}
