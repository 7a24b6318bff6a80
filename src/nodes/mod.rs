//! Node kinds, one file each. A node turns input values and parameters into a
//! value; only [`load`] and [`export`] touch files.

pub mod export;
pub mod load;
