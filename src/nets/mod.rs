//! The StyleDEM networks in candle: the StyleGAN2 [`generator`] and the pSp
//! [`encoder`], loaded from a [`model`] directory written by the trainer, and
//! the W+ [`latent`] operations. The hot layers run on our own fused CPU
//! kernels ([`kernels`], wrapped as candle custom ops in [`ops`]); candle's
//! built-in operations implement the same layers as the reference
//! ([`Backend::Candle`]).

pub mod card;
pub mod encoder;
pub mod generator;
pub mod kernels;
pub mod latent;
pub mod model;
pub mod ops;
pub mod refine;
pub mod rng;
mod weights;

pub use card::ModelCard;
pub use generator::Noise;
pub use latent::{Feature, Latent};
pub use model::Model;
pub use ops::Backend;
pub use refine::Refine;
