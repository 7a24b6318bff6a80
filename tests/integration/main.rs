//! The integration tests, one binary (the library and candle are linked
//! once): each module drives one area end to end through the CLI or the
//! library, against real data and, where one exists, a peer (GDAL,
//! RichDEM, pysheds, fastscapelib, Landlab, Blender, Chromium, Slurm).
//! `cargo test --test integration MODULE::` runs one module.

#[path = "../common/mod.rs"]
mod common;

mod blender;
mod browser;
mod cli;
mod corpus;
mod dataset;
mod engine;
mod gdal;
mod gltf;
mod graphs;
mod latent_graphs;
mod layers;
mod mutations;
mod nets;
mod richdem;
mod roundtrip;
mod shards;
mod tiles_graph;
mod watch;
