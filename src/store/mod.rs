//! A run directory on disk: its tables and the manifest that says what produced them.
//!
//! - [`parquet`]: atomic, Hive-partitioned Parquet tables (written under `.tmp/`, renamed into
//!   place) and the check that a table on disk still holds what the manifest recorded.
//! - [`disk`]: free space on a disk, and a full disk's hint for messages.
//! - [`manifest`]: `manifest.json` — per node its kind, cache key, input keys and tables.
//! - [`snapshot`]: a writer's commits and readers' snapshots, so readers see the last commit.

pub mod disk;
pub mod manifest;
pub mod parquet;
pub mod snapshot;
