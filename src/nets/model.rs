//! A model directory: `card.ron`, `generator.safetensors`, optionally
//! `encoder.safetensors`, and `golden.safetensors` (the trainer's outputs for
//! fixed inputs, read only by the parity tests). Its digest covers every
//! file the networks read, so latents and cache keys name the exact weights.

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use super::card::ModelCard;
use super::encoder::Encoder;
use super::generator::{Generator, Noise};
use super::invert::{self, Refine};
use super::latent::Latent;
use super::ops::Backend;
use super::rng::normal_vec;
use super::weights::Weights;
use crate::error::{Error, Result};
use crate::graph::Digest;
use crate::heightfield::Heightfield;

/// The files of a model directory that define its networks, in digest order.
pub const MODEL_FILES: &[&str] = &["card.ron", "generator.safetensors", "encoder.safetensors"];

/// A loaded model.
pub struct Model {
    pub dir: PathBuf,
    pub card: ModelCard,
    /// blake3 over the card and weight files (absent files hash as empty).
    pub digest: Digest,
    pub generator: Generator,
    pub encoder: Option<Encoder>,
}

fn net_error(dir: &Path, what: &str, e: candle_core::Error) -> Error {
    Error::model(dir, format!("{what}: {e}"))
}

impl Model {
    /// Loads and checks a model directory.
    pub fn load(dir: &Path) -> Result<Model> {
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
        let mut hasher = blake3::Hasher::new();
        for f in MODEL_FILES {
            let p = dir.join(f);
            hasher.update(f.as_bytes());
            match std::fs::read(&p) {
                Ok(bytes) => {
                    hasher.update(&(bytes.len() as u64).to_le_bytes());
                    hasher.update(&bytes);
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    hasher.update(&u64::MAX.to_le_bytes());
                }
                Err(e) => return Err(Error::io(&p, e)),
            }
        }
        let generator =
            Generator::load(&card, &Weights::load(&dir.join("generator.safetensors"))?)?;
        let enc_path = dir.join("encoder.safetensors");
        let encoder = if enc_path.exists() {
            if card.encoder_channels.is_empty() {
                return Err(Error::model(
                    &card_path,
                    "the directory has encoder.safetensors but the card lists no encoder_channels",
                ));
            }
            Some(Encoder::load(&card, &Weights::load(&enc_path)?)?)
        } else {
            None
        };
        Ok(Model {
            dir: dir.to_path_buf(),
            card,
            digest: *hasher.finalize().as_bytes(),
            generator,
            encoder,
        })
    }

    /// Runs the hot layers of both networks on `backend`.
    pub fn set_backend(&mut self, backend: Backend) {
        self.generator.set_backend(backend);
        if let Some(e) = &mut self.encoder {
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
        })
    }

    /// W+ for a batch: `ws` is `[n, num_ws, w_dim]` flat; returns `[n, res, res]`
    /// normalised heights.
    pub fn synthesize(&self, ws: &[f32], n: usize, noise: Noise) -> Result<Vec<f32>> {
        let g = &self.generator;
        let run = || -> candle_core::Result<Vec<f32>> {
            let t = Tensor::from_vec(ws.to_vec(), (n, g.num_ws, g.w_dim), &Device::Cpu)?;
            g.synthesis(&t, noise)?.flatten_all()?.to_vec1::<f32>()
        };
        run().map_err(|e| self.err("synthesis", e))
    }

    /// Normalised heights `[n, res, res]` → W+ `[n, num_ws, w_dim]`.
    pub fn encode_normalised(&self, x: &[f32], n: usize) -> Result<Vec<f32>> {
        let enc = self.encoder.as_ref().ok_or_else(|| {
            Error::model(&self.dir, "this model has no encoder (encoder.safetensors)")
        })?;
        let r = self.card.resolution;
        let run = || -> candle_core::Result<Vec<f32>> {
            let t = Tensor::from_vec(x.to_vec(), (n, 1, r, r), &Device::Cpu)?;
            enc.forward(&t)?.flatten_all()?.to_vec1::<f32>()
        };
        run().map_err(|e| self.err("encoder", e))
    }

    /// Encodes heightfields of exactly the model's size: each is normalised by
    /// its own range (kept in its latent, so Generate can restore metres),
    /// then, with `refine.steps` > 0, refines each latent by gradient descent
    /// through the generator (with its stored noise, as Generate uses).
    pub fn encode(&self, inputs: &[&Heightfield], refine: Refine) -> Result<Vec<Latent>> {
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
        let ws = self.encode_normalised(&x, inputs.len())?;
        let ws = invert::refine(&self.generator, &ws, &x, inputs.len(), Noise::Const, refine)
            .map_err(|e| self.err("refining the encoded latent", e))?;
        let per = self.card.num_ws * self.card.w_dim;
        Ok(ws
            .chunks_exact(per)
            .zip(ranges)
            .zip(inputs)
            .map(|((w, range), hf)| Latent {
                model: self.digest,
                num_ws: self.card.num_ws,
                w_dim: self.card.w_dim,
                ws: w.to_vec(),
                range,
                georef: hf.georef().copied(),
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
        let img = self.synthesize(&ws, latents.len(), noise)?;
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
                    let mut g = *g;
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
                &crate::graph::value::hex(&latent.model)[..12],
                self.card.name,
                &crate::graph::value::hex(&self.digest)[..12]
            )));
        }
        Ok(())
    }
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
