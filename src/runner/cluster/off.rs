//! The cluster's entry points in a binary built without the `cluster` feature: each one answers
//! [`NOT_BUILT`], so `--cluster` and `reachflow cluster` say how to get a binary that has it.

use std::path::PathBuf;

use super::NOT_BUILT;
use crate::runner::frames::{SessionDone, SessionWork};
use crate::stages::{LoopData, RemoteLoops};

/// Queries on a cluster: not in this build.
pub async fn remote_context(_address: &str) -> Result<datafusion::prelude::SessionContext, String> {
    Err(NOT_BUILT.to_string())
}

/// A frame pass on a cluster: not in this build.
pub fn run_sessions(_address: &str, _work: Vec<SessionWork>) -> Result<Vec<SessionDone>, String> {
    Err(NOT_BUILT.to_string())
}

/// An experiment's loops on a cluster: not in this build (the fields are those of the real one,
/// so the runner builds it the same way).
#[derive(Debug, Clone)]
pub struct ClusterLoops {
    /// The scheduler's address (`df://HOST:PORT`).
    pub address: String,
    /// The experiment's id.
    pub node: String,
    /// Its kind.
    pub kind: String,
    /// Its config fields.
    pub fields: serde_json::Value,
    /// The run directory.
    pub run_dir: PathBuf,
}

impl RemoteLoops for ClusterLoops {
    fn run(
        &self,
        _data: &LoopData,
        _count: usize,
        _tick: &(dyn Fn() + Sync),
    ) -> Result<Vec<Vec<u8>>, String> {
        Err(NOT_BUILT.to_string())
    }
}

/// `reachflow cluster scheduler|executor`: not in this build.
pub mod serve {
    use std::net::SocketAddr;

    use super::NOT_BUILT;

    /// How a scheduler would run.
    #[derive(Debug, Clone)]
    pub struct SchedulerOptions {
        /// Where it would listen.
        pub bind: SocketAddr,
        /// Seconds without word from an executor before it is taken for dead.
        pub executor_timeout_s: u64,
    }

    /// How an executor would run.
    #[derive(Debug, Clone)]
    pub struct ExecutorOptions {
        /// The scheduler's address.
        pub scheduler: String,
        /// Where it would serve its results.
        pub bind: SocketAddr,
        /// Tasks at once.
        pub concurrency: usize,
        /// Bytes its memory pool may hold.
        pub memory_limit: Option<u64>,
        /// Folder for its scratch files.
        pub work_dir: std::path::PathBuf,
        /// Seconds between heartbeats.
        pub heartbeat_s: u64,
    }

    /// Not in this build.
    pub async fn start_scheduler(_o: &SchedulerOptions) -> Result<SocketAddr, String> {
        Err(NOT_BUILT.to_string())
    }

    /// Not in this build.
    pub async fn run_executor(_o: &ExecutorOptions) -> Result<(), String> {
        Err(NOT_BUILT.to_string())
    }
}
