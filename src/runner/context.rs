//! The state of a run in progress and its sinks: the manifest, rewritten after every node, and
//! the atomic table writes.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::plan::config_hash;
use super::{NodeOutcome, RunError, RunOptions};
use crate::config::{Node, Pipeline};
use crate::io::mcap_reader::SessionIndex;
use crate::store::manifest::{self, Lost, Manifest, StageRecord, TableRecord};
use crate::store::parquet::TableWriter;
use crate::table::TableDecl;

/// A run in progress: the pipeline, the manifest as it is rewritten after every node, and what
/// earlier steps left for later ones (keys, indexes, files, outcomes).
pub(super) struct Ctx<'a> {
    pub(super) p: &'a Pipeline,
    pub(super) opts: RunOptions,
    pub(super) manifest: Manifest,
    pub(super) keys: HashMap<String, String>,
    pub(super) indexes: HashMap<String, Arc<Vec<SessionIndex>>>,
    pub(super) files: HashMap<String, Vec<PathBuf>>,
    pub(super) outcomes: Vec<NodeOutcome>,
}

impl Ctx<'_> {
    pub(super) fn run_dir(&self) -> &Path {
        &self.p.run_dir
    }

    pub(super) fn fresh(&self, n: &Node, key: &str) -> bool {
        if self.opts.force {
            return false;
        }
        match self.manifest.stages.get(&n.id) {
            Some(rec) => {
                rec.key == key
                    && n.outputs.iter().all(|t| {
                        let Some(table) = rec.tables.get(&t.name) else {
                            return false;
                        };
                        let dir = self.run_dir().join(&table.path);
                        // A table changed on disk since it was written is made again.
                        match crate::store::parquet::check_table(&dir, table.rows) {
                            Ok(()) => true,
                            Err(e) => {
                                eprintln!(
                                    "warning: table `{}`: {e}; stage `{}` runs again",
                                    t.name, n.id
                                );
                                false
                            }
                        }
                    })
            }
            None => false,
        }
    }

    fn save(&mut self) -> Result<(), RunError> {
        self.manifest
            .write(&self.p.run_dir)
            .map(|_| ())
            .map_err(|e| RunError::RunDir {
                path: self.p.run_dir.clone(),
                what: format!("cannot write manifest.json: {e}"),
            })
    }

    pub(super) fn skip(&mut self, n: &Node) {
        let rows = self
            .manifest
            .stages
            .get(&n.id)
            .map(|r| r.tables.iter().map(|(k, t)| (k.clone(), t.rows)).collect())
            .unwrap_or_default();
        self.outcomes.push(NodeOutcome {
            id: n.id.clone(),
            kind: n.kind.clone(),
            ran: false,
            rows,
            seconds: 0.0,
        });
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn record(
        &mut self,
        n: &Node,
        key: String,
        inputs: BTreeMap<String, String>,
        tables: BTreeMap<String, TableRecord>,
        seconds: f64,
        lost: Option<Lost>,
    ) -> Result<(), RunError> {
        let rows = tables.iter().map(|(k, t)| (k.clone(), t.rows)).collect();
        self.manifest.stages.insert(
            n.id.clone(),
            StageRecord {
                kind: n.kind.clone(),
                version: crate::VERSION.to_string(),
                build: crate::BUILD_ID.to_string(),
                config_hash: config_hash(n),
                input_hashes: inputs,
                key,
                tables,
                finished_unix_ms: now_ms(),
                seconds,
                lost,
            },
        );
        self.outcomes.push(NodeOutcome {
            id: n.id.clone(),
            kind: n.kind.clone(),
            ran: true,
            rows,
            seconds,
        });
        self.save()
    }
}

/// Make the empty folder `dir` a run by writing an empty manifest into it (so that a run cut
/// short after its first table still owns its folder); a folder that holds anything is refused.
fn claim_run_dir(dir: &Path) -> Result<(), RunError> {
    let refuse = |what: String| RunError::RunDir {
        path: dir.to_path_buf(),
        what,
    };
    let mut entries = std::fs::read_dir(dir).map_err(|e| refuse(format!("cannot list it: {e}")))?;
    if let Some(first) = entries.next() {
        let first = first.map_err(|e| refuse(format!("cannot list it: {e}")))?;
        return Err(refuse(format!(
            "it is not a reachflow run (no {}) and it is not empty (it holds `{}`): a run replaces \
             the folders named after its tables, so give `run_dir` a new or empty folder",
            manifest::FILE_NAME,
            first.file_name().to_string_lossy()
        )));
    }
    Manifest::default()
        .write(dir)
        .map(|_| ())
        .map_err(|e| refuse(format!("cannot write {}: {e}", manifest::FILE_NAME)))
}

/// Open (or claim) `p`'s run directory and read its manifest: stages no longer in the pipeline
/// are forgotten, and leftovers of an interrupted run are removed.
pub(super) fn open(p: &Pipeline, opts: RunOptions) -> Result<Ctx<'_>, RunError> {
    std::fs::create_dir_all(&p.run_dir).map_err(|e| RunError::RunDir {
        path: p.run_dir.clone(),
        what: format!("cannot create it: {e}"),
    })?;
    let mut manifest = match Manifest::read(&p.run_dir) {
        Ok(Some(m)) => m,
        // A folder without a manifest becomes a run only while it is empty: every table replaces
        // the folder of its name, which in a user's folder (`run_dir: .`) could be their data.
        Ok(None) => {
            claim_run_dir(&p.run_dir)?;
            Manifest::default()
        }
        Err(source) => {
            // Not necessarily reachflow's: the folder may be someone else's, so nothing in it
            // is replaced.
            return Err(RunError::Manifest {
                path: p.run_dir.clone(),
                source,
            });
        }
    };
    manifest.reachflow_version = crate::VERSION.to_string();
    manifest.pipeline = p.name.clone();
    manifest.pipeline_file = p.file.display().to_string();
    // Leftovers of an interrupted run (Ctrl-C, crash) are incomplete by definition.
    let _ = std::fs::remove_dir_all(p.run_dir.join(".tmp"));
    // Forget stages that are no longer in the pipeline file.
    manifest.stages.retain(|id, _| p.node(id).is_some());
    Ok(Ctx {
        p,
        opts,
        manifest,
        keys: HashMap::new(),
        indexes: HashMap::new(),
        files: HashMap::new(),
        outcomes: Vec::new(),
    })
}

fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// Write `batches` as `decl`'s table (atomically) and return its row count.
pub(super) fn write_table(
    run_dir: &Path,
    n: &Node,
    decl: &TableDecl,
    batches: impl Iterator<Item = datafusion::arrow::array::RecordBatch>,
) -> Result<u64, RunError> {
    let terr = |source| RunError::Table {
        id: n.id.clone(),
        source,
    };
    let mut w = TableWriter::create(run_dir, decl).map_err(terr)?;
    for b in batches {
        w.write(&b).map_err(terr)?;
    }
    w.finish().map_err(terr)
}
