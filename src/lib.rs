//! reachflow: recorded orchard RGB-D sessions → columnar datasets → learned reachability.
//!
//! The dataflow (see ARCHITECTURE.md): a pipeline file ([`config`], read with [`yaml`]) declares
//! sources and stages from the registry ([`stages`]); the [`runner`] streams frames from MCAP bags
//! ([`io`]) through frame stages in parallel partitions, runs table stages, and writes every table
//! as Parquet under the run directory with a manifest; [`sql`] queries those tables with
//! DataFusion; [`sim`] records built-in sessions; [`cli`] is the command line.

pub mod arm;
pub mod cli;
pub mod config;
pub mod geometry;
pub mod image;
pub mod io;
pub mod learn;
pub mod plot;
pub mod report;
pub mod runner;
pub mod sim;
pub mod sql;
pub mod stages;
pub mod store;
pub mod table;
pub mod vision;
pub mod yaml;

/// reachflow's version, recorded in every manifest.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// This build's id: a hash of the sources compiled into it (see build.rs). Part of every
/// stage's cache key, so that tables made by one build are not reused by another, and recorded
/// in every manifest.
pub const BUILD_ID: &str = env!("REACHFLOW_BUILD_ID");
