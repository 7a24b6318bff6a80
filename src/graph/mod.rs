//! The graph engine: graph files ([`mod@format`]), validation ([`validate`]),
//! the evaluator ([`eval`]) and its two-tier content-addressed cache
//! ([`cache`]), the files nodes write ([`artifacts`]), sharded builds
//! ([`shards`]), and watch mode ([`watch`]). Vocabulary: a **graph** is a file; a **node** an entry in
//! it; an **input** names another node; a **value** is what a node
//! produces; a **cache key** covers everything that affects a value; a
//! **digest** is the blake3 hash of a value's canonical bytes.
//!
//! The engine knows no node kind and no value type: it works through the
//! two traits of [`node`], [`NodeKind`] and [`EngineValue`], which the
//! terrain vocabulary (`crate::nodes`) implements.

pub mod artifacts;
pub mod cache;
pub mod edit;
pub mod error;
pub mod eval;
pub mod files;
pub mod format;
pub mod hash;
pub mod node;
pub mod shards;
pub mod validate;
pub mod watch;

pub use crate::digest::{Digest, hex};
pub use cache::Cache;
pub use error::{GraphError, GraphErrorKind};
pub use eval::{BuildOptions, BuildReport, NodeReport, Status, build};
pub use format::{Graph, load, parse};
pub use node::{EngineValue, Input, NodeKind, Output, RunContext, Ty};

// Last: the layering check reads a file up to its first test module.
#[cfg(test)]
mod toy;
