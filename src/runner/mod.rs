//! The runner: executes a validated [`Pipeline`] into a run directory.
//!
//! Push model, in dependency order. A source indexes its files in parallel (one file per rayon
//! task) and writes its tables from the index alone. Frame stages rooted at the same source run
//! together in one pass: frames stream from each session in partitions, every frame of a
//! partition is decoded once (in parallel) with the union of what the stages need, and each stage
//! turns the partition into rows. Table stages (SQL) read finished tables through DataFusion.
//! Every table goes through an atomic [`TableWriter`]; `manifest.json` is rewritten after every
//! node, and a node whose cache key (version and build, config, inputs) is unchanged and whose
//! tables exist is skipped unless `force` is set.


pub mod progress;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;
use thiserror::Error;

use crate::config::{Node, NodeConfig, Pipeline};
use crate::io::frame::{self, Frame, Needs};
use crate::io::mcap_reader::{self, RawFrame, ReadError, ReadOptions, SessionIndex};
use crate::io::mcap_scan::Mode;
use crate::store::parquet::{TableError, TableWriter};
use crate::stages::mcap::{FoldersSourceConfig, McapSourceConfig, OnCorrupt};
use crate::stages::{Role, SourceConfig, StageConfig, TableDecl};
use crate::store::manifest::{self, Lost, LostPlace, Manifest, StageRecord, TableRecord};
pub use progress::ProgressMode;
use progress::Task;

/// How to run.
#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    /// Re-run every node even when its cache key is unchanged.
    pub force: bool,
    /// How to show progress.
    pub progress: ProgressMode,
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
    /// The run directory or manifest could not be written.
    #[error("run directory {}: {what}", path.display())]
    RunDir {
        /// The path.
        path: PathBuf,
        /// What went wrong.
        what: String,
    },
}

fn node_err(n: &Node, what: impl Into<String>) -> RunError {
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
}

impl RunSummary {
    /// Whether input was lost (exit code 3).
    pub fn input_lost(&self) -> bool {
        self.lost.any()
    }
}

fn hash_json(v: &serde_json::Value) -> String {
    manifest::hash_bytes(v.to_string().as_bytes())
}

fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// Kind, canonical config and declared output schemas: a new build that changes a table's
/// columns re-runs the stage.
fn config_hash(n: &Node) -> String {
    let schemas: Vec<String> = n
        .outputs
        .iter()
        .map(|t| format!("{}:{:?}", t.name, t.schema))
        .collect();
    hash_json(&serde_json::json!({"kind": n.kind, "config": n.canonical, "outputs": schemas}))
}

/// The cache key of a stage run by this build: equal keys mean the same tables.
fn combined_key(config_hash: &str, inputs: &BTreeMap<String, String>) -> String {
    build_key(crate::BUILD_ID, config_hash, inputs)
}

/// The cache key of a stage run by `build`. It holds the build as well as the version, since a
/// build's constants (a detector's defaults, say) shape the tables as much as the pipeline's
/// config does.
fn build_key(build: &str, config_hash: &str, inputs: &BTreeMap<String, String>) -> String {
    let v = serde_json::json!({
        "version": crate::VERSION,
        "build": build,
        "config": config_hash,
        "inputs": inputs,
    });
    hash_json(&v)
}

struct Ctx<'a> {
    p: &'a Pipeline,
    opts: RunOptions,
    manifest: Manifest,
    keys: HashMap<String, String>,
    indexes: HashMap<String, Arc<Vec<SessionIndex>>>,
    files: HashMap<String, Vec<PathBuf>>,
    outcomes: Vec<NodeOutcome>,
}

impl Ctx<'_> {
    fn run_dir(&self) -> &Path {
        &self.p.run_dir
    }

    fn fresh(&self, n: &Node, key: &str) -> bool {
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

    fn skip(&mut self, n: &Node) {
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
    fn record(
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

/// Run `p`.
pub fn run(p: &Pipeline, opts: RunOptions) -> Result<RunSummary, RunError> {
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
        Err(e) => {
            // Not necessarily reachflow's: the folder may be someone else's, so nothing in it
            // is replaced.
            return Err(RunError::RunDir {
                path: p.run_dir.clone(),
                what: format!(
                    "{e}; if this folder is a reachflow run, delete its {} (every stage then \
                     runs again), else give `run_dir` a new or empty folder",
                    manifest::FILE_NAME
                ),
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
    let mut cx = Ctx {
        p,
        opts,
        manifest,
        keys: HashMap::new(),
        indexes: HashMap::new(),
        files: HashMap::new(),
        outcomes: Vec::new(),
    };
    let mut done: Vec<String> = Vec::new();
    for n in &p.nodes {
        if done.contains(&n.id) {
            continue;
        }
        match &n.config {
            NodeConfig::Source(SourceConfig::Mcap(c)) => run_source(&mut cx, n, c)?,
            NodeConfig::Source(SourceConfig::Folders(c)) => run_folders(&mut cx, n, c)?,
            NodeConfig::Stage(StageConfig::Sql(c)) => {
                run_table(&mut cx, n, TableJob::Sql(&c.query))?
            }
            NodeConfig::Stage(StageConfig::Envelope(c)) => {
                run_table(&mut cx, n, TableJob::Envelope(c))?
            }
            NodeConfig::Stage(StageConfig::Filter(c)) => {
                run_table(&mut cx, n, TableJob::Filter(c))?
            }
            NodeConfig::Stage(StageConfig::ActiveLearning(c)) => {
                run_table(&mut cx, n, TableJob::ActiveLearning(c))?
            }
            NodeConfig::Stage(StageConfig::FilterEval(c)) => {
                run_table(&mut cx, n, TableJob::FilterEval(c))?
            }
            NodeConfig::Stage(_) => {
                let group = frame_group(&mut cx, n);
                done.extend(group.iter().map(|m| m.id.clone()));
                run_frame_group(&mut cx, n, group)?;
            }
        }
    }
    let mut lost = Lost::default();
    for rec in cx.manifest.stages.values() {
        if let Some(l) = &rec.lost {
            lost.bytes += l.bytes;
            lost.chunks += l.chunks;
            lost.messages += l.messages;
            lost.frames += l.frames;
            lost.places.extend(l.places.iter().cloned());
        }
    }
    let _ = std::fs::remove_dir(p.run_dir.join(".tmp"));
    Ok(RunSummary {
        run_dir: p.run_dir.clone(),
        outcomes: cx.outcomes,
        lost,
    })
}

fn read_options(c: &McapSourceConfig) -> ReadOptions {
    ReadOptions {
        topics: c.topics.clone(),
        mode: match c.on_corrupt {
            OnCorrupt::Fail => Mode::Fail,
            OnCorrupt::Recover => Mode::Recover,
        },
        sync_tolerance_ms: c.sync_tolerance_ms,
    }
}

fn source_read_options(s: &SourceConfig) -> ReadOptions {
    match s {
        SourceConfig::Mcap(c) => read_options(c),
        SourceConfig::Folders(c) => folder_read_options(c),
    }
}

fn folder_read_options(c: &FoldersSourceConfig) -> ReadOptions {
    ReadOptions {
        topics: crate::stages::mcap::Topics::default(),
        mode: Mode::Fail,
        sync_tolerance_ms: (c.frame_period_ms / 2.0).min(1.0),
    }
}

fn folder_spec(c: &FoldersSourceConfig) -> crate::io::folders::FolderSpec {
    crate::io::folders::FolderSpec {
        rgb: c.rgb.clone(),
        depth: c.depth.clone(),
        rgb_calibration: PathBuf::from(&c.rgb_calibration),
        depth_calibration: PathBuf::from(&c.depth_calibration),
        frame_period_ms: c.frame_period_ms,
        arm_translation_m: c.arm_translation_m,
    }
}

/// A `folders` source: fingerprint the image files (size + mtime: hashing gigabytes of BMP on
/// every run would cost more than the import), import into `<run>/_imports/<id>/` (names starting with `_` can never clash with a table) when they
/// changed, then index the recorded MCAP files like an `mcap` source.
fn run_folders(cx: &mut Ctx<'_>, n: &Node, c: &FoldersSourceConfig) -> Result<(), RunError> {
    let start = Instant::now();
    let spec = folder_spec(c);
    let sessions = crate::io::folders::sessions(&spec).map_err(|e| node_err(n, e))?;
    if sessions.is_empty() {
        return Err(node_err(
            n,
            format!(
                "no files match `{}` or `{}` (relative to the working directory)",
                c.rgb, c.depth
            ),
        ));
    }
    let mut inputs = BTreeMap::new();
    let mut paths: Vec<PathBuf> =
        vec![spec.rgb_calibration.clone(), spec.depth_calibration.clone()];
    for s in &sessions {
        for (r, d) in s.frames.values() {
            paths.extend(r.iter().cloned());
            paths.extend(d.iter().cloned());
        }
    }
    for p in &paths {
        let md = std::fs::metadata(p).map_err(|e| RunError::Read {
            id: n.id.clone(),
            source: ReadError::Io {
                file: p.clone(),
                source: e,
            },
        })?;
        let mtime = md
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        inputs.insert(
            format!("file:{}", p.display()),
            format!("size={} mtime_ns={mtime}", md.len()),
        );
    }
    let key = combined_key(&config_hash(n), &inputs);
    cx.keys.insert(n.id.clone(), key.clone());
    let import_dir = cx.run_dir().join("_imports").join(&n.id);
    let imported = |dir: &Path| -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
            .map(|rd| {
                rd.flatten()
                    .map(|e| e.path())
                    .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    };
    if cx.fresh(n, &key) && !imported(&import_dir).is_empty() {
        cx.files.insert(n.id.clone(), imported(&import_dir));
        cx.skip(n);
        return Ok(());
    }
    let _ = std::fs::remove_dir_all(&import_dir);
    let total: u64 = sessions.iter().map(|s| s.frames.len() as u64).sum();
    let task = Task::new(
        cx.opts.progress,
        &format!("{} import", n.id),
        total,
        "frames",
    );
    crate::io::folders::import(&spec, &import_dir, &|k| task.inc(k)).map_err(|e| node_err(n, e))?;
    task.finish(&format!(
        "recorded {} sessions into {}",
        sessions.len(),
        import_dir.display()
    ));
    let files = imported(&import_dir);
    cx.files.insert(n.id.clone(), files.clone());
    finish_source(cx, n, &files, key, inputs, &folder_read_options(c), start)
}

fn glob_files(n: &Node, patterns: &[String]) -> Result<Vec<PathBuf>, RunError> {
    let mut files = Vec::new();
    for pat in patterns {
        let paths =
            glob::glob(pat).map_err(|e| node_err(n, format!("bad path pattern `{pat}`: {e}")))?;
        for p in paths {
            match p {
                Ok(p) if p.is_file() => files.push(p),
                Ok(_) => {}
                Err(e) => return Err(node_err(n, format!("cannot list `{pat}`: {e}"))),
            }
        }
    }
    files.sort();
    files.dedup();
    Ok(files)
}

/// The marker `generate:` leaves once every session is recorded; it holds the generate config,
/// so an interrupted recording or a changed config records again instead of reading a partial
/// or stale set.
const GENERATED_MARKER: &str = ".reachflow-generated.json";

fn source_files(
    n: &Node,
    c: &McapSourceConfig,
    progress: ProgressMode,
) -> Result<Vec<PathBuf>, RunError> {
    let mut files = glob_files(n, &c.paths)?;
    if let Some(g) = &c.generate {
        let marker = Path::new(&g.out_dir).join(GENERATED_MARKER);
        let wanted = serde_json::json!({"generate": g, "simulator": crate::sim::SIMULATOR_VERSION})
            .to_string();
        let done = std::fs::read_to_string(&marker).is_ok_and(|m| m == wanted);
        if !done || files.is_empty() {
            if !files.is_empty() {
                eprintln!(
                    "[{}] {} holds an incomplete or differently configured recording; recording it again",
                    n.id, g.out_dir
                );
            }
            let counts = match g.total_frames {
                Some(t) => crate::sim::split_frames(t, g.sessions),
                None => vec![g.frames_per_session; g.sessions as usize],
            };
            let task = Task::new(
                progress,
                &format!("{} generate", n.id),
                counts.iter().map(|&c| u64::from(c)).sum(),
                "frames",
            );
            let _ = std::fs::remove_file(&marker);
            let written =
                crate::sim::record_sessions(Path::new(&g.out_dir), &counts, g.seed, &|k| {
                    task.inc(k)
                })
                .map_err(|e| node_err(n, format!("cannot record the built-in sessions: {e}")))?;
            // Sessions of an earlier, larger recording in `out_dir` are not part of this one.
            let canon = |p: &Path| std::fs::canonicalize(p).ok();
            let kept: Vec<PathBuf> = written.iter().filter_map(|w| canon(w)).collect();
            let out_canon = canon(Path::new(&g.out_dir));
            for f in glob_files(n, &c.paths)? {
                let Some(fc) = canon(&f) else { continue };
                let stale = !kept.contains(&fc)
                    && fc.parent().map(Path::to_path_buf) == out_canon
                    && fc
                        .file_name()
                        .is_some_and(|x| x.to_string_lossy().starts_with("session-"));
                if stale {
                    let _ = std::fs::remove_file(&f);
                }
            }
            std::fs::write(&marker, &wanted)
                .map_err(|e| node_err(n, format!("cannot write {}: {e}", marker.display())))?;
            task.finish(&format!(
                "recorded {} sessions into {}",
                written.len(),
                g.out_dir
            ));
            files = glob_files(n, &c.paths)?;
            if files.is_empty() {
                return Err(node_err(
                    n,
                    format!(
                        "recorded sessions into `{}` but `paths` ({}) does not match them",
                        g.out_dir,
                        c.paths.join(", ")
                    ),
                ));
            }
        }
    }
    if files.is_empty() {
        return Err(node_err(
            n,
            format!(
                "no file matches `paths` ({}), relative to {}",
                c.paths.join(", "),
                std::env::current_dir()
                    .map(|d| d.display().to_string())
                    .unwrap_or_else(|_| "the working directory".into())
            ),
        ));
    }
    Ok(files)
}

fn index_all(
    n: &Node,
    files: &[PathBuf],
    opts: &ReadOptions,
    progress: ProgressMode,
) -> Result<Vec<SessionIndex>, RunError> {
    let task = Task::new(
        progress,
        &format!("{} index", n.id),
        files.len() as u64,
        "files",
    );
    let results: Vec<Result<SessionIndex, ReadError>> = files
        .par_iter()
        .map(|f| {
            // One file: its chunks in parallel; several: a file per core already.
            let r = mcap_reader::index_file_with(f, opts, files.len() == 1);
            task.inc(1);
            r
        })
        .collect();
    let mut out = Vec::with_capacity(results.len());
    for r in results {
        out.push(r.map_err(|source| RunError::Read {
            id: n.id.clone(),
            source,
        })?);
    }
    let mut seen: HashMap<String, &Path> = HashMap::new();
    for idx in &mut out {
        idx.session = crate::table::safe_partition_value(&idx.session);
    }
    for idx in &out {
        if let Some(prev) = seen.insert(idx.session.clone(), &idx.file) {
            return Err(node_err(
                n,
                format!(
                    "session `{}` comes from two files, {} and {}; sessions must be unique",
                    idx.session,
                    prev.display(),
                    idx.file.display()
                ),
            ));
        }
    }
    let frames: usize = out.iter().map(|i| i.frames.len()).sum();
    task.finish(&format!("{} sessions, {frames} frames", out.len()));
    for idx in out.iter().filter(|i| i.frames.is_empty()) {
        eprintln!(
            "warning: {}: session `{}` has no colour image paired with a depth image (stamps \
             within `sync_tolerance_ms`); its messages are listed in `{}_unpaired`",
            idx.file.display(),
            idx.session,
            n.id
        );
    }
    Ok(out)
}

fn source_lost(indexes: &[SessionIndex]) -> Option<Lost> {
    let mut l = Lost::default();
    for idx in indexes {
        let (b, c, m) = idx.lost();
        l.bytes += b;
        l.chunks += c;
        l.messages += m;
        for d in &idx.report.damage {
            l.places.push(LostPlace {
                file: idx.file.display().to_string(),
                offset: d.offset,
                bytes: d.bytes,
                what: d.what.clone(),
            });
        }
    }
    l.any().then_some(l)
}

fn run_source(cx: &mut Ctx<'_>, n: &Node, c: &McapSourceConfig) -> Result<(), RunError> {
    let start = Instant::now();
    let files = source_files(n, c, cx.opts.progress)?;
    let mut inputs = BTreeMap::new();
    for f in &files {
        let h = manifest::hash_file(f).map_err(|e| RunError::Read {
            id: n.id.clone(),
            source: ReadError::Io {
                file: f.clone(),
                source: e,
            },
        })?;
        inputs.insert(format!("file:{}", f.display()), h);
    }
    let key = combined_key(&config_hash(n), &inputs);
    cx.keys.insert(n.id.clone(), key.clone());
    cx.files.insert(n.id.clone(), files.clone());
    if cx.fresh(n, &key) {
        cx.skip(n);
        if let Some(l) = cx.manifest.stages.get(&n.id).and_then(|r| r.lost.clone()) {
            report_lost(&n.id, &l);
        }
        return Ok(());
    }
    finish_source(cx, n, &files, key, inputs, &read_options(c), start)
}

/// Index `files`, write the source's tables and record them.
fn finish_source(
    cx: &mut Ctx<'_>,
    n: &Node,
    files: &[PathBuf],
    key: String,
    inputs: BTreeMap<String, String>,
    opts: &ReadOptions,
    start: Instant,
) -> Result<(), RunError> {
    let files = files.to_vec();
    let opts = opts.clone();
    let indexes = index_all(n, &files, &opts, cx.opts.progress)?;
    let batches = crate::stages::mcap::batches(&n.outputs, &indexes).map_err(|e| node_err(n, e))?;
    let mut tables = BTreeMap::new();
    for (decl, batch) in n.outputs.iter().zip(batches) {
        let rows = write_table(cx.run_dir(), n, decl, std::iter::once(batch))?;
        tables.insert(decl.name.clone(), TableRecord::of(decl, rows));
    }
    let lost = source_lost(&indexes);
    if let Some(l) = &lost {
        report_lost(&n.id, l);
    }
    cx.indexes.insert(n.id.clone(), Arc::new(indexes));
    cx.record(n, key, inputs, tables, start.elapsed().as_secs_f64(), lost)
}

fn report_lost(id: &str, l: &Lost) {
    eprintln!(
        "warning: source `{id}` lost input: {} bytes, {} chunks, {} messages, {} frames",
        l.bytes, l.chunks, l.messages, l.frames
    );
    for p in &l.places {
        eprintln!(
            "  {}: byte {}: {} ({} bytes)",
            p.file, p.offset, p.what, p.bytes
        );
    }
}

fn write_table(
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

/// The root source of a frame-aligned node.
fn root_source<'p>(p: &'p Pipeline, n: &'p Node) -> Option<&'p Node> {
    let mut cur = n;
    for _ in 0..p.nodes.len() + 1 {
        if cur.role == Role::Source {
            return Some(cur);
        }
        cur = p.node(cur.upstream.first()?)?;
    }
    None
}

/// Frame stages sharing `first`'s root source, in order; computes their keys.
fn frame_group<'p>(cx: &mut Ctx<'p>, first: &'p Node) -> Vec<&'p Node> {
    let root = root_source(cx.p, first).map(|r| r.id.clone());
    let mut group = Vec::new();
    for n in &cx.p.nodes {
        if n.role != Role::Frame || root_source(cx.p, n).map(|r| r.id.clone()) != root {
            continue;
        }
        let inputs: BTreeMap<String, String> = n
            .upstream
            .iter()
            .map(|u| (u.clone(), cx.keys.get(u).cloned().unwrap_or_default()))
            .collect();
        let key = combined_key(&config_hash(n), &inputs);
        cx.keys.insert(n.id.clone(), key);
        group.push(n);
    }
    group
}

/// Whether `n` (transitively) reads the table of the group member `id`.
fn depends_on(group: &[&Node], n: &Node, id: &str) -> bool {
    let mut todo: Vec<&str> = n.upstream.iter().map(String::as_str).collect();
    let mut seen: Vec<&str> = Vec::new();
    while let Some(u) = todo.pop() {
        if u == id {
            return true;
        }
        if seen.contains(&u) {
            continue;
        }
        seen.push(u);
        if let Some(m) = group.iter().find(|m| m.id == u) {
            todo.extend(m.upstream.iter().map(String::as_str));
        }
    }
    false
}

/// How many frames are decoded and processed together.
fn partition_size() -> usize {
    (rayon::current_num_threads() * 4).clamp(8, 64)
}

/// A frame stage of a frame group while it runs: its configuration, its writer (when its table
/// is stale) and where its inputs are.
struct Running<'n> {
    ctx: crate::stages::StageContext,
    node: &'n Node,
    cfg: Box<dyn crate::stages::FrameStage>,
    writer: Option<TableWriter>,
    /// Positions in `running` of this stage's frame-stage inputs, in `inputs` order.
    upstream: Vec<usize>,
    /// Their ids.
    upstream_ids: Vec<String>,
}

/// One partition of a session, decoded: per frame (in frame order) the decoded frame or why it
/// could not be, with the record offsets of its colour and depth messages.
struct Decoded {
    frames: Vec<Result<Frame, frame::FrameError>>,
    places: Vec<(u64, u64)>,
}

/// Decode the raw frames of one partition in parallel, in frame order, into colour buffers
/// from `spare` where there are some.
fn decode_partition(
    session: &Arc<str>,
    buf: &mut [RawFrame],
    needs: Needs,
    spare: &std::sync::Mutex<Vec<Vec<u8>>>,
) -> Decoded {
    buf.sort_by_key(|r| r.frame);
    let reuse: Vec<Vec<u8>> = {
        let mut pool = spare.lock().unwrap_or_else(|e| e.into_inner());
        (0..buf.len())
            .map(|_| pool.pop().unwrap_or_default())
            .collect()
    };
    let frames = buf
        .par_iter()
        .zip(reuse)
        .map(|(r, px)| frame::decode_reusing(session.clone(), r, needs, px))
        .collect();
    Decoded {
        frames,
        places: buf.iter().map(|r| r.offsets).collect(),
    }
}

/// Run every stage of a frame group over one decoded partition and write the stale stages'
/// rows. A frame that could not be decoded is skipped and recorded under `on_corrupt: recover`,
/// and is an error otherwise. The colour buffers go back to `spare`.
fn run_partition(
    batch: Decoded,
    (root, idx, opts): (&Node, &SessionIndex, &ReadOptions),
    (session, calib): (&Arc<str>, &crate::geometry::SessionCalib),
    running: &mut [Running<'_>],
    (lost_frames, lost_places): (&mut u64, &mut Vec<LostPlace>),
    spare: &std::sync::Mutex<Vec<Vec<u8>>>,
) -> Result<(), RunError> {
    let mut frames = Vec::with_capacity(batch.frames.len());
    for (d, place) in batch.frames.into_iter().zip(batch.places) {
        // The record of the image that failed (colour first, it is decoded first).
        let offset = match &d {
            Err(frame::FrameError::Cdr { role: "depth", .. }) => place.1,
            Err(frame::FrameError::Image { source, .. })
                if source.to_string().contains("depth") =>
            {
                place.1
            }
            _ => place.0,
        };
        match d {
            Ok(f) => frames.push(f),
            Err(e) if opts.mode == Mode::Recover => {
                *lost_frames += 1;
                lost_places.push(LostPlace {
                    file: idx.file.display().to_string(),
                    offset,
                    bytes: 0,
                    what: e.to_string(),
                });
            }
            Err(e) => {
                return Err(RunError::Read {
                    id: root.id.clone(),
                    source: ReadError::Corrupt {
                        file: idx.file.clone(),
                        offset,
                        what: format!("{e} (set `on_corrupt: recover` to skip such frames)"),
                    },
                });
            }
        }
    }
    let mut outputs: Vec<datafusion::arrow::array::RecordBatch> = Vec::with_capacity(running.len());
    for r in running.iter_mut() {
        let upstream: Vec<&datafusion::arrow::array::RecordBatch> =
            r.upstream.iter().map(|&i| &outputs[i]).collect();
        let part = crate::stages::Partition {
            session,
            frames: &frames,
            upstream: &upstream,
            upstream_ids: &r.upstream_ids,
            calib,
        };
        let batch = r
            .cfg
            .run(&part, &r.node.outputs[0].schema, &r.ctx)
            .map_err(|e| node_err(r.node, e))?;
        if let Some(w) = r.writer.as_mut() {
            w.write(&batch).map_err(|source| RunError::Table {
                id: r.node.id.clone(),
                source,
            })?;
        }
        outputs.push(batch);
    }
    // The colour pixels go to the next partitions' decoding.
    spare
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .extend(frames.into_iter().filter_map(|f| f.rgb.map(|i| i.data)));
    Ok(())
}

fn run_frame_group(cx: &mut Ctx<'_>, first: &Node, group: Vec<&Node>) -> Result<(), RunError> {
    let start = Instant::now();
    let stale: Vec<&Node> = group
        .iter()
        .copied()
        .filter(|n| {
            let key = cx.keys.get(&n.id).cloned().unwrap_or_default();
            !cx.fresh(n, &key)
        })
        .collect();
    for n in &group {
        if !stale.iter().any(|s| s.id == n.id) {
            cx.skip(n);
        }
    }
    if stale.is_empty() {
        return Ok(());
    }
    let Some(root) = root_source(cx.p, first) else {
        return Err(node_err(first, "has no source upstream"));
    };
    let NodeConfig::Source(src) = &root.config else {
        return Err(node_err(first, "has no source upstream"));
    };
    let opts = source_read_options(src);
    let indexes = match cx.indexes.get(&root.id) {
        Some(i) => i.clone(),
        None => {
            let files = cx.files.get(&root.id).cloned().unwrap_or_default();
            Arc::new(index_all(root, &files, &opts, cx.opts.progress)?)
        }
    };
    // A stale stage needs the rows of its frame-stage inputs for every partition: those inputs
    // run again (they are deterministic) even when their own tables are fresh, but only stale
    // stages write.
    let mut compute: Vec<&Node> = Vec::new();
    for n in &group {
        let needed = stale
            .iter()
            .any(|s| s.id == n.id || depends_on(&group, s, &n.id));
        if needed {
            compute.push(n);
        }
    }
    let mut running: Vec<Running<'_>> = Vec::new();
    let mut needs = Needs::default();
    for n in &compute {
        let built = match &n.config {
            NodeConfig::Stage(s) => s.build_frame_stage().map_err(|e| node_err(n, e))?,
            NodeConfig::Source(_) => None,
        };
        let Some(cfg) = built else {
            return Err(node_err(n, "is not a frame stage"));
        };
        let decl = n
            .outputs
            .first()
            .ok_or_else(|| node_err(n, "declares no table"))?;
        let writer = if stale.iter().any(|s| s.id == n.id) {
            Some(
                TableWriter::create(cx.run_dir(), decl).map_err(|source| RunError::Table {
                    id: n.id.clone(),
                    source,
                })?,
            )
        } else {
            None
        };
        let mut upstream = Vec::new();
        let mut upstream_ids = Vec::new();
        for u in &n.upstream {
            match running.iter().position(|r| &r.node.id == u) {
                Some(i) => {
                    upstream.push(i);
                    upstream_ids.push(u.clone());
                }
                None if cx.p.node(u).is_some_and(|m| m.role == Role::Frame) => {
                    return Err(node_err(
                        n,
                        format!(
                            "input `{u}` reads another source; a frame stage's inputs must all \
                             come from one source"
                        ),
                    ));
                }
                None => {}
            }
        }
        needs = needs.union(cfg.needs());
        running.push(Running {
            ctx: crate::stages::StageContext {
                run_dir: cx.run_dir().to_path_buf(),
                id: n.id.clone(),
            },
            node: n,
            cfg,
            writer,
            upstream,
            upstream_ids,
        });
    }
    let total: u64 = indexes.iter().map(|i| i.frames.len() as u64).sum();
    let label = stale
        .iter()
        .map(|n| n.id.as_str())
        .collect::<Vec<_>>()
        .join("+");
    let task = Task::new(cx.opts.progress, &label, total, "frames");
    let psize = partition_size();
    let mut lost_frames = 0u64;
    let mut lost_places = Vec::new();
    // Colour buffers of decoded frames, handed back by the stages to the decoding of the next
    // partitions.
    let spare: std::sync::Mutex<Vec<Vec<u8>>> = std::sync::Mutex::new(Vec::new());
    for idx in indexes.iter() {
        let session: Arc<str> = idx.session.as_str().into();
        let calib = idx.calib();
        // Reading and decoding run on a thread of their own, one partition ahead of the stages:
        // the MCAP walk and its chunk decompression are serial, and on the main thread they
        // left the cores idle for an eighth of the pass. `sync_channel(1)` bounds what is read
        // ahead to one decoded partition (besides the one being decoded).
        let (tx, rx) = std::sync::mpsc::sync_channel::<Decoded>(1);
        let mut failure: Option<RunError> = None;
        let streamed = std::thread::scope(|scope| {
            let reader = scope.spawn(|| {
                // The sender moves into the reader, so that the stages' loop ends with it.
                let tx = tx;
                let mut buf: Vec<RawFrame> = Vec::with_capacity(psize);
                let send = |buf: &mut Vec<RawFrame>| -> Result<(), String> {
                    let batch = decode_partition(&session, buf, needs, &spare);
                    buf.clear();
                    tx.send(batch).map_err(|_| "stopped".to_string())
                };
                let streamed = mcap_reader::stream_frames(idx, opts.mode, &mut |raw| {
                    buf.push(raw);
                    if buf.len() >= psize {
                        send(&mut buf)?;
                    }
                    Ok(())
                });
                if streamed.is_ok() && !buf.is_empty() {
                    // The stages stopped early only on an error, which is reported instead.
                    let _ = send(&mut buf);
                }
                streamed
            });
            for batch in rx.iter() {
                let n = batch.places.len() as u64;
                let stepped = run_partition(
                    batch,
                    (root, idx, &opts),
                    (&session, &calib),
                    &mut running,
                    (&mut lost_frames, &mut lost_places),
                    &spare,
                );
                if let Err(e) = stepped {
                    failure = Some(e);
                    break;
                }
                task.inc(n);
            }
            // Dropping the receiver (on an error) stops the reader at its next partition.
            drop(rx);
            reader.join()
        });
        if let Some(e) = failure {
            return Err(e);
        }
        let streamed = streamed.map_err(|_| RunError::Read {
            id: root.id.clone(),
            source: ReadError::Corrupt {
                file: idx.file.clone(),
                offset: 0,
                what: "the reading thread stopped unexpectedly".into(),
            },
        })?;
        streamed.map_err(|source| RunError::Read {
            id: root.id.clone(),
            source,
        })?;
        // The session is complete: write its files' footers now, so that their buffered row
        // groups do not stay in memory for the rest of the pass.
        for r in running.iter_mut() {
            if let Some(w) = r.writer.as_mut() {
                w.close_session(&session)
                    .map_err(|source| RunError::Table {
                        id: r.node.id.clone(),
                        source,
                    })?;
            }
        }
    }
    task.finish(&format!("{total} frames"));
    let seconds = start.elapsed().as_secs_f64();
    let mut lost = (lost_frames > 0).then(|| Lost {
        frames: lost_frames,
        places: lost_places,
        ..Lost::default()
    });
    if let Some(l) = &lost {
        report_lost(&root.id, l);
    }
    for r in running {
        let n = r.node;
        let Some(writer) = r.writer else {
            continue;
        };
        let rows = writer.finish().map_err(|source| RunError::Table {
            id: n.id.clone(),
            source,
        })?;
        let decl = &n.outputs[0];
        let mut tables = BTreeMap::new();
        tables.insert(decl.name.clone(), TableRecord::of(decl, rows));
        let inputs: BTreeMap<String, String> = n
            .upstream
            .iter()
            .map(|u| (u.clone(), cx.keys.get(u).cloned().unwrap_or_default()))
            .collect();
        let key = cx.keys.get(&n.id).cloned().unwrap_or_default();
        // The loss belongs to the pass, not to each stage: record it once.
        cx.record(n, key, inputs, tables, seconds, lost.take())?;
    }
    Ok(())
}

/// What a table stage or experiment computes from its registered inputs.
enum TableJob<'a> {
    /// One query.
    Sql(&'a str),
    /// The workspace envelope with the input's labelled candidates.
    Envelope(&'a crate::stages::envelope::EnvelopeConfig),
    /// A saved model applied to a featurize table.
    Filter(&'a crate::stages::filter::FilterConfig),
    /// The active-learning experiments.
    ActiveLearning(&'a crate::stages::active_learning::ActiveLearningConfig),
    /// The IK-filter evaluation.
    FilterEval(&'a crate::stages::filter_eval::FilterEvalConfig),
}

/// The joined candidates of a learning experiment's two inputs.
async fn learn_candidates(
    ctx: &datafusion::prelude::SessionContext,
    inputs: &[crate::table::InputTable],
    features: &[String],
) -> Result<crate::stages::learn_input::Candidates, String> {
    use crate::stages::learn_input::{Candidates, check_inputs, query};
    let (f, l) = check_inputs(inputs, features).map_err(|p| p.message)?;
    let rows = crate::sql::collect(ctx, &query(&f, &l, features))
        .await
        .map_err(|e| format!("reading `{f}` joined with `{l}` failed: {e}"))?
        .1;
    let c = Candidates::from_batches(&rows, features.len())?;
    if c.dropped > 0 {
        eprintln!(
            "note: {} candidates of `{f}` have a missing or non-finite feature and are left out",
            c.dropped
        );
    }
    Ok(c)
}

fn run_table(cx: &mut Ctx<'_>, n: &Node, job: TableJob<'_>) -> Result<(), RunError> {
    let start = Instant::now();
    let inputs: BTreeMap<String, String> = n
        .upstream
        .iter()
        .map(|u| (u.clone(), cx.keys.get(u).cloned().unwrap_or_default()))
        .collect();
    let key = combined_key(&config_hash(n), &inputs);
    cx.keys.insert(n.id.clone(), key.clone());
    // A filter evaluation's model file is an output too: a missing one re-runs it.
    let model_lost = matches!(job, TableJob::FilterEval(_))
        && !cx
            .run_dir()
            .join("_models")
            .join(format!("{}.json", n.id))
            .is_file();
    if cx.fresh(n, &key) && !model_lost {
        cx.skip(n);
        return Ok(());
    }
    let decls = n.outputs.clone();
    let decl = decls
        .first()
        .ok_or_else(|| node_err(n, "declares no table"))?
        .clone();
    let schemas: Vec<_> = decls.iter().map(|d| d.schema.clone()).collect();
    let run_dir = cx.run_dir().to_path_buf();
    let progress = cx.opts.progress;
    let tables: Vec<(String, TableRecord)> = n
        .inputs
        .iter()
        .filter_map(|name| {
            cx.manifest
                .tables()
                .get(name.as_str())
                .map(|t| (name.clone(), (*t).clone()))
        })
        .collect();
    let input_tables: Vec<crate::table::InputTable> = n
        .inputs
        .iter()
        .filter_map(|name| {
            cx.p.tables()
                .get(name)
                .map(|(_, t)| crate::table::InputTable {
                    name: name.clone(),
                    schema: t.schema.clone(),
                    frame_aligned: t.by_session,
                })
        })
        .collect();
    let rt = crate::sql::runtime().map_err(|e| node_err(n, e.to_string()))?;
    // One list of batches per declared table, in declaration order.
    let produced: Vec<Vec<datafusion::arrow::array::RecordBatch>> = rt
        .block_on(async {
            let ctx = datafusion::prelude::SessionContext::new();
            for (name, t) in &tables {
                crate::sql::register(&ctx, &run_dir, name, t)
                    .await
                    .map_err(|e| e.to_string())?;
            }
            let first_input = || n.inputs.first().cloned().ok_or("has no input".to_string());
            match job {
                TableJob::Sql(query) => crate::sql::collect(&ctx, query)
                    .await
                    .map(|r| vec![r.1])
                    .map_err(|e| format!("query failed: {e}")),
                TableJob::Envelope(c) => {
                    let rows = match n.inputs.first() {
                        Some(t) => {
                            crate::sql::collect(&ctx, &c.input_query(t))
                                .await
                                .map_err(|e| format!("reading `{t}` failed: {e}"))?
                                .1
                        }
                        None => Vec::new(),
                    };
                    let dir = run_dir.join("_envelope").join(&n.id);
                    c.run(&rows, &decl.schema, &dir).map(|b| vec![vec![b]])
                }
                TableJob::Filter(c) => {
                    let t = first_input()?;
                    let rows = crate::sql::collect(&ctx, &c.input_query(&t))
                        .await
                        .map_err(|e| format!("reading `{t}` failed: {e}"))?
                        .1;
                    c.run(&rows, &decl.schema).map(|b| vec![vec![b]])
                }
                TableJob::ActiveLearning(c) => {
                    let data = learn_candidates(&ctx, &input_tables, &c.features).await?;
                    let loops = c.loop_count() as u64;
                    let task = Task::new(progress, &n.id, loops, "loops");
                    let out = c.run(&data, &schemas, &|| task.inc(1))?;
                    task.finish(&format!("{} candidates", data.len()));
                    Ok(out.into_iter().map(|b| vec![b]).collect())
                }
                TableJob::FilterEval(c) => {
                    let data = learn_candidates(&ctx, &input_tables, &c.features).await?;
                    let task = Task::new(progress, &n.id, c.repetitions as u64, "repetitions");
                    let model = run_dir.join("_models").join(format!("{}.json", n.id));
                    let out = c.run(&data, &schemas, &model, &|| task.inc(1))?;
                    task.finish(&format!("model written to {}", model.display()));
                    Ok(out.into_iter().map(|b| vec![b]).collect())
                }
            }
        })
        .map_err(|e| node_err(n, e))?;
    if produced.len() != decls.len() {
        return Err(node_err(
            n,
            format!(
                "produced {} tables but declares {}",
                produced.len(),
                decls.len()
            ),
        ));
    }
    let mut out = BTreeMap::new();
    for (decl, batches) in decls.iter().zip(produced) {
        let mut fixed = Vec::with_capacity(batches.len());
        for b in batches {
            // Columns by name: the declared order puts a partition column last.
            let cols = decl
                .schema
                .fields()
                .iter()
                .map(|f| {
                    b.column_by_name(f.name()).cloned().ok_or_else(|| {
                        node_err(
                            n,
                            format!(
                                "result lacks planned column `{}` of `{}`",
                                f.name(),
                                decl.name
                            ),
                        )
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
            let b = datafusion::arrow::array::RecordBatch::try_new(decl.schema.clone(), cols)
                .map_err(|e| {
                    node_err(
                        n,
                        format!(
                            "result does not match the planned schema of `{}`: {e}",
                            decl.name
                        ),
                    )
                })?;
            fixed.push(b);
        }
        let rows = write_table(&run_dir, n, decl, fixed.into_iter())?;
        out.insert(decl.name.clone(), TableRecord::of(decl, rows));
    }
    cx.record(n, key, inputs, out, start.elapsed().as_secs_f64(), None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_build_gets_another_cache_key() {
        let inputs: BTreeMap<String, String> = [("frames".into(), "abc".into())].into();
        let key = build_key("0123456789abcdef", "config", &inputs);
        assert_eq!(key, build_key("0123456789abcdef", "config", &inputs));
        assert_ne!(key, build_key("fedcba9876543210", "config", &inputs));
        assert_eq!(
            combined_key("config", &inputs),
            build_key(crate::BUILD_ID, "config", &inputs)
        );
        assert_eq!(crate::BUILD_ID.len(), 16);
    }
}
