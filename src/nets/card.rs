//! `card.ron`: a model's configuration and provenance, written by the trainer
//! (`training/styledem_train/export.py`).

use std::collections::BTreeMap;

use serde::Deserialize;

/// The card's format version this build reads.
pub const CARD_FORMAT: u32 = 1;

/// A model card.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename = "ModelCard")]
pub struct ModelCard {
    pub format: u32,
    pub name: String,
    /// Patch size in cells (a power of two, at least 4).
    pub resolution: usize,
    /// W+ layers: 2·log2(resolution) − 2.
    pub num_ws: usize,
    pub z_dim: usize,
    pub w_dim: usize,
    pub mapping_depth: usize,
    /// Feature channels of the synthesis block at each resolution.
    pub channels: BTreeMap<usize, usize>,
    /// Channels of the encoder's input convolution and its four stages
    /// (empty for a model without an encoder).
    #[serde(default)]
    pub encoder_channels: Vec<usize>,
    /// The resolution of the encoder's feature head (res/4, res/8 or
    /// res/16): it also predicts a correction of the generator's features
    /// and skip image there, which a latent carries (0: none).
    #[serde(default)]
    pub encoder_feature_res: usize,
    /// Whether the feature head also reads what the W+ path alone
    /// reconstructs (the input minus the generator's output for the
    /// encoded W+), so that encoding runs the generator once.
    #[serde(default)]
    pub encoder_feature_residual: bool,
    /// Whether the directory also has `encoder-wplus.safetensors`: an
    /// encoder of the same architecture without a head, trained for W+
    /// alone, which the W+-only encodings (SuperResolve's patches) use
    /// instead of the main encoder's W+ path. A main encoder trained with a
    /// residual head leaves the fine relief to the generator and smooths
    /// its W+ for that; super-resolution needs W+ that carries detail itself.
    #[serde(default)]
    pub wplus_encoder: bool,
    /// The up/down-sampling FIR filter (StyleGAN2's [1, 3, 3, 1]).
    pub filter: Vec<f32>,
    /// Cell size of the patches the model was trained on, in metres.
    pub cell_size_m: f64,
    pub normalisation: String,
    /// Training provenance and measurements, as the trainer wrote them.
    #[serde(default)]
    pub training: BTreeMap<String, ron::Value>,
    /// For a generator conditioned on relief: the mean and standard
    /// deviation of ln(relief in metres) over the training patches, which
    /// standardise a latent's range into the mapping's conditioning input.
    #[serde(default)]
    pub log_relief_mean: Option<f64>,
    #[serde(default)]
    pub log_relief_std: Option<f64>,
}

impl ModelCard {
    /// The mapping's conditioning input for an elevation range: the
    /// standardised log relief, or `None` for an unconditioned model.
    pub fn relief_condition(&self, range: (f32, f32)) -> Option<f32> {
        let (m, s) = (self.log_relief_mean?, self.log_relief_std?);
        let relief = f64::from(range.1 - range.0).max(1e-3);
        Some(((relief.ln() - m) / s) as f32)
    }

    /// The feature head's (resolution, channels), if the encoder has one.
    pub fn feature_shape(&self) -> Option<(usize, usize)> {
        let f = self.encoder_feature_res;
        (f != 0).then(|| (f, self.channels.get(&f).copied().unwrap_or(0)))
    }

    /// W+ layers that the synthesis uses up to and including its block at
    /// `res` (2·log2(res) − 3): the layers a feature correction there was
    /// predicted with.
    pub fn layers_through(res: usize) -> usize {
        (2 * res.trailing_zeros() as usize).saturating_sub(3)
    }

    /// Checks the card's internal consistency; returns why it is inconsistent.
    pub fn check(&self) -> Result<(), String> {
        if self.format != CARD_FORMAT {
            return Err(format!(
                "card format {} is not supported (this build reads format {CARD_FORMAT})",
                self.format
            ));
        }
        let r = self.resolution;
        if r < 4 || !r.is_power_of_two() || r > 4096 {
            return Err(format!(
                "resolution {r} must be a power of two from 4 to 4096"
            ));
        }
        let want_ws = 2 * r.trailing_zeros() as usize - 2;
        if self.num_ws != want_ws {
            return Err(format!(
                "num_ws is {} but a {r}² model has {want_ws} W+ layers",
                self.num_ws
            ));
        }
        let mut res = 4;
        while res <= r {
            match self.channels.get(&res) {
                Some(&c) if c > 0 => {}
                _ => return Err(format!("channels has no entry for resolution {res}")),
            }
            res *= 2;
        }
        if self.filter != [1.0, 3.0, 3.0, 1.0] {
            return Err(format!(
                "filter {:?} is not supported (only StyleGAN2's [1, 3, 3, 1])",
                self.filter
            ));
        }
        if !self.encoder_channels.is_empty() && self.encoder_channels.len() != 5 {
            return Err("encoder_channels must list 5 channel counts".into());
        }
        if r < 16 && !self.encoder_channels.is_empty() {
            return Err("an encoder needs a resolution of at least 16".into());
        }
        if self.wplus_encoder && self.encoder_channels.is_empty() {
            return Err("wplus_encoder is set but the card lists no encoder".into());
        }
        let f = self.encoder_feature_res;
        if self.encoder_feature_residual && f == 0 {
            return Err("encoder_feature_residual is set but encoder_feature_res is 0".into());
        }
        if f != 0 {
            if self.encoder_channels.is_empty() {
                return Err("encoder_feature_res is set but the card lists no encoder".into());
            }
            if ![r / 4, r / 8, r / 16].contains(&f) || f < 4 {
                return Err(format!(
                    "encoder_feature_res {f} must be res/4, res/8 or res/16 and at least 4"
                ));
            }
        }
        if !(self.cell_size_m.is_finite() && self.cell_size_m > 0.0) {
            return Err(format!(
                "cell_size_m {} must be a positive number",
                self.cell_size_m
            ));
        }
        match (self.log_relief_mean, self.log_relief_std) {
            (None, None) => {}
            (Some(m), Some(s)) if m.is_finite() && s.is_finite() && s > 0.0 => {}
            (Some(_), Some(_)) => {
                return Err("log_relief_mean must be finite and log_relief_std positive".into());
            }
            _ => {
                return Err("log_relief_mean and log_relief_std are given together".into());
            }
        }
        if self.z_dim == 0 || self.w_dim == 0 || self.mapping_depth == 0 {
            return Err("z_dim, w_dim and mapping_depth must be positive".into());
        }
        Ok(())
    }
}
