//! The runner: executes a validated [`Pipeline`] into a run directory.
//!
//! Planning is apart from execution. [`plan`] orders the pipeline into steps and owns the cache
//! keys; each step runs through the operators its kinds build:
//! - [`sources`]: a source indexes its files in parallel and writes its tables from the index;
//! - [`frames`]: the frame stages rooted at one source run together in one pass over its
//!   sessions, each partition of frames decoded once with the union of the stages' needs;
//! - [`tables`]: table stages and experiments read finished tables through DataFusion.
//!
//! Every table goes through an atomic writer ([`context`]); `manifest.json` is rewritten after
//! every node, and a node whose cache key (version and build, config, inputs) is unchanged and
//! whose tables exist is skipped unless `force` is set.

pub mod cluster;
mod context;
mod cpu;
mod frames;
pub mod plan;
pub mod progress;
mod sessions;
mod sources;
mod tables;

use std::collections::BTreeMap;
use std::path::PathBuf;

use thiserror::Error;

use crate::config::{Node, Pipeline};
use crate::io::mcap_reader::ReadError;
use crate::stages::Role;
use crate::store::manifest::{self, Lost, ManifestError};
use crate::store::parquet::TableError;
pub use cpu::process_cpu_time;
use plan::Step;
pub use progress::ProgressMode;
pub use sessions::SessionCounts;

/// How to run.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Re-run every node even when its cache key is unchanged.
    pub force: bool,
    /// How to show progress.
    pub progress: ProgressMode,
    /// Run frame passes on the Ballista cluster whose scheduler is at this `df://HOST:PORT`
    /// (see [`cluster`]); `None`: in this process.
    pub cluster: Option<String>,
}

/// Why a run failed.
#[derive(Debug, Error)]
pub enum RunError {
    /// A source could not read its input.
    #[error("source `{id}`: {source}")]
    Read {
        /// Source id.
        id: String,
        /// The reading error (names the file and, for damage, the byte offset).
        #[source]
        source: ReadError,
    },
    /// A node failed.
    #[error("{role} `{id}`: {what}")]
    Node {
        /// `source`, `stage`.
        role: &'static str,
        /// Node id.
        id: String,
        /// What went wrong, and the fix where known.
        what: String,
    },
    /// A table could not be written.
    #[error("stage `{id}`: {source}")]
    Table {
        /// Node id.
        id: String,
        /// The table error.
        #[source]
        source: TableError,
    },
    /// Another reachflow run is writing the run directory.
    #[error(
        "{} is being written by another reachflow run ({holder}); wait for it to finish, or \
         give this pipeline another `run_dir`",
        path.display()
    )]
    Busy {
        /// The run directory.
        path: PathBuf,
        /// Which run holds it: "pid N, since T".
        holder: String,
    },
    /// The run directory or manifest could not be written.
    #[error("run directory {}: {what}", path.display())]
    RunDir {
        /// The path.
        path: PathBuf,
        /// What went wrong.
        what: String,
    },
    /// A `generate:` section would record more than its disk has room for; nothing was recorded.
    #[error("source `{id}`: {what}")]
    NoRoom {
        /// The source.
        id: String,
        /// The estimate, the free space and what to change.
        what: String,
    },
    /// The run directory holds a `manifest.json` that cannot be read; nothing in it is touched.
    #[error(
        "run directory {}: {source}; if this folder is a reachflow run, delete its {} (every \
         stage then runs again), else give `run_dir` a new or empty folder",
        path.display(),
        manifest::FILE_NAME
    )]
    Manifest {
        /// The run directory.
        path: PathBuf,
        /// Why its manifest cannot be read.
        #[source]
        source: ManifestError,
    },
}

/// What `p` would need that this machine does not have, checked without running anything (for
/// `run` and `validate`): each `generate:` section's recording against its disk's free space.
pub fn check_resources(p: &Pipeline) -> Vec<RunError> {
    p.nodes
        .iter()
        .filter_map(|n| match &n.config {
            crate::stages::KindConfig::Mcap(c) => {
                sources::generate_fits(c)
                    .err()
                    .map(|what| RunError::NoRoom {
                        id: n.id.clone(),
                        what,
                    })
            }
            _ => None,
        })
        .collect()
}

pub(crate) fn node_err(n: &Node, what: impl Into<String>) -> RunError {
    RunError::Node {
        role: if n.role == Role::Source {
            "source"
        } else {
            "stage"
        },
        id: n.id.clone(),
        what: what.into(),
    }
}

/// What happened to one node.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeOutcome {
    /// Node id.
    pub id: String,
    /// Its kind.
    pub kind: String,
    /// Whether it ran (false: skipped, cache key unchanged).
    pub ran: bool,
    /// Rows per table.
    pub rows: BTreeMap<String, u64>,
    /// Seconds it took this time.
    pub seconds: f64,
    /// For a frame stage: how many sessions it processed, kept and removed.
    pub sessions: Option<SessionCounts>,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Per node, in execution order.
    pub outcomes: Vec<NodeOutcome>,
    /// Input lost to damage, summed over sources (including skipped ones, from the manifest).
    pub lost: Lost,
    /// The frame passes that ran here (not on a cluster), in order.
    pub passes: Vec<PassFigures>,
}

/// What one frame pass cost: its frames, wall time and the process's CPU time over it.
#[derive(Debug, Clone)]
pub struct PassFigures {
    /// The pass's stale stages, by id, in order.
    pub stages: Vec<String>,
    /// Frames it read.
    pub frames: u64,
    /// Wall seconds.
    pub seconds: f64,
    /// CPU seconds of the whole process over the pass, every thread (`None`: no process clock).
    pub cpu_seconds: Option<f64>,
}

impl PassFigures {
    /// CPU milliseconds a frame.
    pub fn cpu_ms_per_frame(&self) -> Option<f64> {
        let cpu = self.cpu_seconds?;
        (self.frames > 0).then(|| cpu * 1e3 / self.frames as f64)
    }
}

impl RunSummary {
    /// Whether input was lost (exit code 3).
    pub fn input_lost(&self) -> bool {
        self.lost.any()
    }
}

/// Run `p`: every step of its plan, in order.
pub fn run(p: &Pipeline, opts: RunOptions) -> Result<RunSummary, RunError> {
    // Before anything is written: recordings that would not fit are refused whole.
    if let Some(e) = check_resources(p).into_iter().next() {
        return Err(e);
    }
    let mut cx = context::open(p, opts)?;
    for step in plan::plan(p) {
        match step {
            Step::Source(n) => {
                let spec = sources::spec_of(n).ok_or_else(|| node_err(n, "is not a source"))?;
                sources::run(&mut cx, n, &spec)?
            }
            Step::Frames(group) => frames::run(&mut cx, &group)?,
            Step::Table(n) => tables::run(&mut cx, n)?,
        }
    }
    let mut lost = Lost::default();
    for rec in cx.manifest.stages.values() {
        if let Some(l) = &rec.lost {
            lost.add(l);
        }
    }
    let _ = std::fs::remove_dir(p.run_dir.join(".tmp"));
    Ok(RunSummary {
        run_dir: p.run_dir.clone(),
        outcomes: cx.outcomes,
        lost,
        passes: cx.passes,
    })
}

#[cfg(test)]
mod tests {
    //! The registry's example kind (`stages/example.rs`, `kind: frame_index`) through a whole
    //! pipeline: nothing but its file and its registry line made it work.

    use crate::sim::{SceneKind, SessionSpec, write_session};

    /// The example kind is usable everywhere a kind is, with no other site changed.
    #[test]
    fn a_new_kind_runs_in_a_pipeline() {
        let dir = tempfile::tempdir().expect("temp dir");
        let bags = dir.path().join("bags");
        std::fs::create_dir_all(&bags).expect("bags dir");
        let mut spec = SessionSpec::kinect("s1", 5, 11);
        spec.rgb_size = (64, 48);
        spec.depth_size = (32, 24);
        spec.scene = SceneKind::Pattern;
        write_session(&bags.join("s1.mcap"), &spec, &|_| {}).expect("write session");
        let file = dir.path().join("p.yaml");
        let text = format!(
            "name: t\nrun_dir: {}\nsources:\n  - {{id: frames, kind: mcap, paths: [\"{}/*.mcap\"]}}\n\
             stages:\n  - {{id: numbered, kind: frame_index, inputs: [frames], offset: 100}}\n",
            dir.path().join("run").display(),
            bags.display()
        );
        std::fs::write(&file, text).expect("pipeline file");
        let p = crate::config::load(&file).expect("the pipeline validates");
        assert!(crate::stages::kind_doc("frame_index").is_some());
        let opts = super::RunOptions {
            progress: super::ProgressMode::Quiet,
            ..Default::default()
        };
        let summary = super::run(&p, opts).expect("runs");
        let rows: u64 = summary
            .outcomes
            .iter()
            .filter(|o| o.id == "numbered")
            .flat_map(|o| o.rows.values())
            .sum();
        assert_eq!(rows, 5, "one row per frame");
        // A bad value is reported at its key by the schema the registry made from the type.
        std::fs::write(
            &file,
            "name: t\nsources:\n  - {id: frames, kind: mcap, paths: [x.mcap]}\nstages:\n  \
             - {id: numbered, kind: frame_index, inputs: [frames], offset: -1}\n",
        )
        .expect("pipeline file");
        let err = crate::config::load(&file).expect_err("a negative offset is refused");
        assert!(err.to_string().contains("offset"), "{err}");
    }
}
