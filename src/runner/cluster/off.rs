//! The cluster's entry points in a binary built without the `cluster` feature: each one answers
//! [`NOT_BUILT`], so `--cluster` and `reachflow cluster` say how to get a binary that has it.

use super::NOT_BUILT;
use super::options::ClusterLoops;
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
    pub use crate::runner::cluster::options::{ExecutorOptions, SchedulerOptions};

    /// Not in this build.
    pub async fn start_scheduler(_o: &SchedulerOptions) -> Result<SocketAddr, String> {
        Err(NOT_BUILT.to_string())
    }

    /// Not in this build.
    pub async fn run_executor(_o: &ExecutorOptions) -> Result<(), String> {
        Err(NOT_BUILT.to_string())
    }
}
