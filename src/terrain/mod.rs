//! Terrain operations on heightfields: pure functions, no I/O.
//!
//! - [`resample`]: bicubic enlarging, area-averaging shrinking, square metric cells.
//! - [`blend`]: Lerp and MaskBlend (brush strokes).
//! - [`fill`]: void (nodata) filling by multigrid membrane inpainting.
//! - [`retarget`]: histogram matching (exact CDF) and mean/range matching.
//! - [`hydrology`]: priority-flood filling and complete breaching.
//! - [`drainage`]: D8 flow routing, drainage areas and drainage-network figures.
//! - [`erosion`]: stream-power incision and hillslope diffusion (Braun & Willett 2013).
//! - [`maps`]: derived layers (slope, aspect, curvature, flow, wetness, bands).
//! - [`metrics`]: drainage, slope and spectrum measures of realism.
//! - [`tiling`]: half-overlapping patches and minimum-error-cut stitching.

pub mod blend;
pub mod drainage;
pub mod erosion;
pub mod fill;
pub mod hydrology;
pub mod introsort;
pub mod maps;
pub mod metrics;
pub mod resample;
pub mod retarget;
pub mod sketch;
pub mod tiling;

pub use fill::fill_voids;
pub use resample::{resample_to_cell_size, resample_to_size, to_square_cells};
