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
use crate::store::snapshot::CommitGuard;
use crate::table::TableDecl;

/// A run in progress: the pipeline, the manifest as it is rewritten after every node, and what
/// earlier steps left for later ones (keys, indexes, files, outcomes).
pub(super) struct Ctx<'a> {
    /// The run directory's writer lock, held as long as the run.
    _lock: std::fs::File,
    pub(super) p: &'a Pipeline,
    pub(super) opts: RunOptions,
    pub(super) manifest: Manifest,
    pub(super) keys: HashMap<String, String>,
    /// Per source and frame stage: each session's key, by session.
    pub(super) session_keys: HashMap<String, BTreeMap<String, String>>,
    pub(super) indexes: HashMap<String, Arc<Vec<SessionIndex>>>,
    pub(super) files: HashMap<String, Vec<PathBuf>>,
    pub(super) outcomes: Vec<NodeOutcome>,
    pub(super) passes: Vec<super::PassFigures>,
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

    /// Take a fresh source's session keys from its record; false when the record has none (a
    /// manifest of an earlier version), and the source must run to make them.
    pub(super) fn load_session_keys(&mut self, n: &Node) -> bool {
        let Some(rec) = self.manifest.stages.get(&n.id) else {
            return false;
        };
        if rec.sessions.is_empty() {
            return false;
        }
        let keys = rec
            .sessions
            .iter()
            .map(|(s, p)| (s.clone(), p.key.clone()))
            .collect();
        self.session_keys.insert(n.id.clone(), keys);
        true
    }

    /// Whether the frame stage `n`'s partitions of `session` were made under `key` and hold on
    /// disk the rows recorded for them.
    pub(super) fn fresh_part(&self, n: &Node, session: &str, key: &str) -> bool {
        if self.opts.force {
            return false;
        }
        let Some(rec) = self.manifest.stages.get(&n.id) else {
            return false;
        };
        let Some(part) = rec.sessions.get(session).filter(|p| p.key == key) else {
            return false;
        };
        n.outputs.iter().all(|t| {
            let (Some(table), Some(&rows)) = (rec.tables.get(&t.name), part.rows.get(&t.name))
            else {
                return false;
            };
            let dir = self
                .run_dir()
                .join(&table.path)
                .join(format!("session={session}"));
            if rows == 0 && !dir.exists() {
                return true;
            }
            // A partition changed on disk since it was written is made again.
            match crate::store::parquet::check_table(&dir, rows) {
                Ok(()) => true,
                Err(e) => {
                    eprintln!(
                        "warning: table `{}`, session `{session}`: {e}; stage `{}` processes it \
                         again",
                        t.name, n.id
                    );
                    false
                }
            }
        })
    }

    /// Start a commit: the exclusive commit lock, held while tables move into place and the
    /// manifest that records them is saved, so readers' snapshots see both or neither
    /// ([`crate::store::snapshot`]).
    pub(super) fn commit(&self) -> Result<CommitGuard, RunError> {
        commit_lock(&self.p.run_dir)
    }

    pub(super) fn save(&mut self) -> Result<(), RunError> {
        self.manifest
            .write(&self.p.run_dir)
            .map(|_| ())
            .map_err(|e| RunError::RunDir {
                path: self.p.run_dir.clone(),
                what: format!(
                    "cannot write manifest.json: {e}{}",
                    crate::store::disk::full_disk_hint(&e.to_string())
                ),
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
            sessions: None,
        });
    }

    /// Report `n` as run in `seconds`, with the rows its record holds.
    pub(super) fn ran(&mut self, n: &Node, seconds: f64) {
        self.skip(n);
        if let Some(o) = self.outcomes.last_mut() {
            o.ran = true;
            o.seconds = seconds;
        }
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
                sessions: BTreeMap::new(),
            },
        );
        self.outcomes.push(NodeOutcome {
            id: n.id.clone(),
            kind: n.kind.clone(),
            ran: true,
            rows,
            seconds,
            sessions: None,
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
    let ours =
        |name: &std::ffi::OsStr| name == LOCK_FILE || name == crate::store::snapshot::COMMIT_LOCK;
    let first = entries.find(|e| e.as_ref().map_or(true, |e| !ours(&e.file_name())));
    if let Some(first) = first {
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

/// The exclusive commit lock of `run_dir` (also taken where no [`Ctx`] is at hand).
pub(super) fn commit_lock(run_dir: &Path) -> Result<CommitGuard, RunError> {
    crate::store::snapshot::commit(run_dir).map_err(|e| RunError::RunDir {
        path: run_dir.to_path_buf(),
        what: format!(
            "cannot take its commit lock ({}): {e}",
            crate::store::snapshot::COMMIT_LOCK
        ),
    })
}

/// The file whose OS lock makes one run the only writer of a run directory.
pub const LOCK_FILE: &str = ".reachflow.lock";

/// Take the writer lock of `dir` (an OS file lock, released when the process ends, however it
/// ends), or say which run holds it. The holder's pid and start time are written into the file
/// for that message.
fn lock(dir: &Path) -> Result<std::fs::File, RunError> {
    use std::io::{Read, Seek, Write};
    let path = dir.join(LOCK_FILE);
    let failed = |e: std::io::Error| RunError::RunDir {
        path: dir.to_path_buf(),
        what: format!("cannot lock it through {LOCK_FILE}: {e}"),
    };
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(failed)?;
    match f.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut holder = String::new();
            let _ = f.read_to_string(&mut holder);
            return Err(RunError::Busy {
                path: dir.to_path_buf(),
                holder: describe_holder(&holder),
            });
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(failed(e)),
    }
    let me = format!(
        "pid {} since_unix_s {}\n",
        std::process::id(),
        now_ms() / 1000
    );
    f.set_len(0)
        .and_then(|_| f.rewind())
        .and_then(|_| f.write_all(me.as_bytes()))
        .map_err(failed)?;
    Ok(f)
}

/// "pid N, since T" from a lock file's `pid N since_unix_s S`.
fn describe_holder(text: &str) -> String {
    let words: Vec<&str> = text.split_whitespace().collect();
    let value = |key: &str| {
        words
            .windows(2)
            .find(|w| w[0] == key)
            .and_then(|w| w[1].parse::<i64>().ok())
    };
    let since = value("since_unix_s")
        .and_then(datafusion::arrow::temporal_conversions::timestamp_s_to_datetime)
        .map(|t| format!(", since {t} UTC"))
        .unwrap_or_default();
    match value("pid") {
        Some(pid) => format!("pid {pid}{since}"),
        None => "its pid is not recorded".to_string(),
    }
}

/// Open (or claim) `p`'s run directory and read its manifest: stages no longer in the pipeline
/// are forgotten, and leftovers of an interrupted run are removed. The run holds the directory's
/// writer lock from here on; a second run on it fails at once ([`RunError::Busy`]).
pub(super) fn open(p: &Pipeline, opts: RunOptions) -> Result<Ctx<'_>, RunError> {
    std::fs::create_dir_all(&p.run_dir).map_err(|e| RunError::RunDir {
        path: p.run_dir.clone(),
        what: format!("cannot create it: {e}"),
    })?;
    let lock_existed = p.run_dir.join(LOCK_FILE).exists();
    let lock = lock(&p.run_dir)?;
    // A folder that is refused keeps nothing of this run.
    let refused = |e: RunError| {
        if !lock_existed {
            let _ = std::fs::remove_file(p.run_dir.join(LOCK_FILE));
        }
        e
    };
    let mut manifest = match Manifest::read(&p.run_dir) {
        Ok(Some(m)) => m,
        // A folder without a manifest becomes a run only while it is empty: every table replaces
        // the folder of its name, which in a user's folder (`run_dir: .`) could be their data.
        Ok(None) => {
            claim_run_dir(&p.run_dir).map_err(refused)?;
            Manifest::default()
        }
        Err(source) => {
            // Not necessarily reachflow's: the folder may be someone else's, so nothing in it
            // is replaced.
            return Err(refused(RunError::Manifest {
                path: p.run_dir.clone(),
                source,
            }));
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
        _lock: lock,
        p,
        opts,
        manifest,
        keys: HashMap::new(),
        session_keys: HashMap::new(),
        indexes: HashMap::new(),
        files: HashMap::new(),
        outcomes: Vec::new(),
        passes: Vec::new(),
    })
}

pub(super) fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// Write `batches` as `decl`'s table under `.tmp/`; [`finish_table`] moves it into place.
pub(super) fn stage_table(
    run_dir: &Path,
    n: &Node,
    decl: &TableDecl,
    batches: impl Iterator<Item = datafusion::arrow::array::RecordBatch>,
) -> Result<TableWriter, RunError> {
    let terr = |source| RunError::Table {
        id: n.id.clone(),
        source,
    };
    let mut w = TableWriter::create(run_dir, decl).map_err(terr)?;
    for b in batches {
        w.write(&b).map_err(terr)?;
    }
    Ok(w)
}

/// Move a table written by [`stage_table`] into place (in a commit: [`Ctx::commit`]) and return
/// its row count.
pub(super) fn finish_table(n: &Node, w: TableWriter) -> Result<u64, RunError> {
    w.finish().map_err(|source| RunError::Table {
        id: n.id.clone(),
        source,
    })
}
