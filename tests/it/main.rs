//! reachflow's integration tests: one binary, helpers in `common`.

mod arm;
#[cfg(feature = "cluster")]
mod cluster;
mod common;
mod config;
mod disk;
mod folders;
mod layers;
mod learning;
mod mcap;
mod model;
mod perception;
mod report;
mod runner;
mod sim;
mod sql;
