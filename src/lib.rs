//! styledem: author terrains as reproducible dataflow graphs.
//!
//! - [`heightfield`]: the grid of elevations every operation works on.
//! - [`io`]: GeoTIFF, SRTM `.hgt`, ESRI ASCII, 16-bit PNG and RAW in and out,
//!   and the hillshade preview.
//! - [`terrain`]: terrain operations (resampling, void filling).
//! - [`dataset`]: training patches cut from real DEM tiles.
//! - [`nets`]: the StyleDEM generator and encoder, and W+ latents.
//! - [`pipeline`]: the patch pipelines (super-resolution, the cascade).
//! - [`graph`]: the graph engine, which knows no terrain; [`nodes`]: the
//!   node kinds, the terrain vocabulary it evaluates.
//! - [`realism`]: the realism evaluations (`eval`, `eval-sr`, `eval-cascade`);
//!   [`progress`]: their progress reports.
//!
//! The library never prints; errors are [`Error`], grouped by cause.

pub mod dataset;
pub mod digest;
pub mod error;
pub mod graph;
pub mod heightfield;
pub mod io;
pub mod nets;
pub mod nodes;
pub mod pipeline;
pub mod progress;
pub mod realism;
pub mod safetensors_file;
pub mod serve;
pub mod terrain;

pub use error::{Error, Result};
pub use heightfield::{Crs, GeoRef, Heightfield};
