//! What the cluster's entry points take, in every build (with the `cluster` feature or without):
//! the options of `reachflow cluster scheduler|executor` and the handle an experiment gives its
//! loops to.

use std::net::SocketAddr;
use std::path::PathBuf;

/// How a scheduler runs.
#[derive(Debug, Clone)]
pub struct SchedulerOptions {
    /// Where it listens (port 0: any free port).
    pub bind: SocketAddr,
    /// Seconds without word from an executor after which it is taken for dead and its tasks are
    /// run elsewhere. An executor whose task slots are all busy does not poll, so this must be
    /// longer than the longest task (a session's pass on one executor).
    pub executor_timeout_s: u64,
}

/// How an executor runs.
#[derive(Debug, Clone)]
pub struct ExecutorOptions {
    /// The scheduler's address (`HOST:PORT`).
    pub scheduler: String,
    /// Where it serves its results (Arrow Flight).
    pub bind: SocketAddr,
    /// Tasks (sessions) it runs at once.
    pub concurrency: usize,
    /// Bytes its DataFusion memory pool may hold (`None`: Ballista's default).
    pub memory_limit: Option<u64>,
    /// Folder for its scratch files.
    pub work_dir: PathBuf,
    /// Seconds between its heartbeats.
    pub heartbeat_s: u64,
}

/// An experiment's loops handed to the cluster at `address`.
#[derive(Debug, Clone)]
pub struct ClusterLoops {
    /// The scheduler's address (`df://HOST:PORT`).
    pub address: String,
    /// The experiment's id.
    pub node: String,
    /// Its kind.
    pub kind: String,
    /// Its config fields ([`crate::stages::KindConfig::fields`]).
    pub fields: serde_json::Value,
    /// The run directory, where the loops' data file goes while they run.
    pub run_dir: PathBuf,
}
