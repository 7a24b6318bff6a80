//! The graph engine: graph files ([`mod@format`]), validation ([`validate`]),
//! the evaluator ([`eval`]) and its two-tier content-addressed cache
//! ([`cache`]), and watch mode ([`watch`]). Vocabulary: a **graph** is a file; a **node** an entry in it;
//! an **input** names another node; a **value** is what a node produces; a
//! **cache key** covers everything that affects a value; a **digest** is the
//! blake3 hash of a value's canonical bytes.

pub mod cache;
pub mod edit;
pub mod error;
pub mod eval;
pub mod files;
pub mod format;
pub mod hash;
pub mod validate;
pub mod value;
pub mod watch;

pub use cache::Cache;
pub use error::{GraphError, GraphErrorKind};
pub use eval::{BuildOptions, BuildReport, NodeReport, Status, build};
pub use format::{Graph, load, parse};
pub use value::{Digest, Value, ValueType};
