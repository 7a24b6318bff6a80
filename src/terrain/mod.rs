//! Terrain operations on heightfields: pure functions, no I/O.
//!
//! - [`resample`]: bicubic enlarging, area-averaging shrinking, square metric cells.
//! - [`fill`]: void (nodata) filling by multigrid membrane inpainting.

pub mod fill;
pub mod resample;

pub use fill::fill_voids;
pub use resample::{resample_to_cell_size, resample_to_size, to_square_cells};
