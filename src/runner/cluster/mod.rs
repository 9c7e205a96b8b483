//! A run's independent work on an Apache DataFusion Ballista cluster.
//!
//! `reachflow run PIPELINE --cluster df://HOST:PORT` turns each frame pass into one physical
//! plan, a [`PartsExec`] of [`SessionParts`], with one partition per session to process, and
//! submits it to the cluster's scheduler. Each partition runs on an executor: it loads the
//! pipeline, runs the pass's frame stages over its session ([`super::frames::run_session`]) and
//! stages the session's `session=<s>` partitions in a folder of its own under `<run>/.tmp/` (a
//! task Ballista retries stages afresh). It returns one small row: the written tables' rows and
//! staged folders. The run that submitted the plan moves each session's staged partitions into
//! its tables and records the session in the manifest in one commit
//! ([`crate::store::snapshot`]), so nothing is added twice and readers never see a session half
//! moved.
//!
//! An experiment's learning loops (one per seed, protocol, strategy and initial size) go the same
//! way, as a plan of [`LoopParts`]: the run writes the loops' features and labels once into the
//! run directory, each partition runs one loop on an executor and returns its curve and queries,
//! and the run builds the experiment's tables from them as it would from loops run here
//! ([`ClusterLoops`]). The queries of table stages and experiments run on the cluster as well
//! ([`remote_context`]).
//!
//! [`ReachCodec`] carries the plans to the scheduler and executors, which are reachflow's own
//! binary (`reachflow cluster scheduler`, `reachflow cluster executor`, [`serve`]), so the codec
//! and every kind are on every node. Executors read the recordings and write the run directory at
//! the paths the submitting run sees, in its working folder: one machine, or storage shared at
//! the same paths (NFS).

//!
//! The cluster support is the cargo feature `cluster` (off by default: Ballista and its gRPC
//! stack add about a quarter to a cold build). A binary built without it still parses the
//! `--cluster` options and says how to get a binary that has it ([`NOT_BUILT`]).

#[cfg(feature = "cluster")]
mod codec;
#[cfg(feature = "cluster")]
mod exec;
#[cfg(feature = "cluster")]
mod jobs;
#[cfg(feature = "cluster")]
mod loops;
#[cfg(not(feature = "cluster"))]
mod off;
mod options;
#[cfg(feature = "cluster")]
pub mod serve;

#[cfg(feature = "cluster")]
pub use codec::ReachCodec;
#[cfg(feature = "cluster")]
pub use exec::{Parts, PartsExec};
#[cfg(feature = "cluster")]
pub use jobs::{SessionParts, remote_context, run_sessions};
#[cfg(feature = "cluster")]
pub use loops::LoopParts;
#[cfg(not(feature = "cluster"))]
pub use off::{remote_context, run_sessions, serve};
pub use options::ClusterLoops;

/// What a binary built without the `cluster` feature says when asked to use a cluster.
pub const NOT_BUILT: &str = "this reachflow was built without cluster support: build it with \
     `cargo build --release --features cluster` (or `cargo install --path . --features cluster`)";

/// Whether this binary can use a cluster: `Err(NOT_BUILT)` when it was built without the
/// `cluster` feature.
pub fn available() -> Result<(), String> {
    if cfg!(feature = "cluster") {
        Ok(())
    } else {
        Err(NOT_BUILT.to_string())
    }
}

/// `http://HOST:PORT` from a `df://HOST:PORT` (or `http://`, or bare `HOST:PORT`) address.
pub fn scheduler_url(address: &str) -> Result<String, String> {
    let rest = address
        .strip_prefix("df://")
        .or_else(|| address.strip_prefix("http://"))
        .unwrap_or(address);
    let (host, port) = rest.rsplit_once(':').ok_or_else(|| {
        format!(
            "`{address}` is not a scheduler address: give df://HOST:PORT, e.g. df://127.0.0.1:50050"
        )
    })?;
    let port: u16 = port
        .trim_end_matches('/')
        .parse()
        .map_err(|_| format!("`{address}`: the port `{port}` is not a number from 1 to 65535"))?;
    if host.is_empty() || port == 0 {
        return Err(format!(
            "`{address}` is not a scheduler address: give df://HOST:PORT, e.g. df://127.0.0.1:50050"
        ));
    }
    Ok(format!("http://{host}:{port}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scheduler_address_is_df_host_port() {
        assert_eq!(
            scheduler_url("df://127.0.0.1:50050").unwrap(),
            "http://127.0.0.1:50050"
        );
        assert_eq!(scheduler_url("node7:6000").unwrap(), "http://node7:6000");
        let e = scheduler_url("df://node7").unwrap_err();
        assert!(e.contains("df://HOST:PORT"), "{e}");
        let e = scheduler_url("df://node7:http").unwrap_err();
        assert!(e.contains("not a number"), "{e}");
    }
}
