//! Sources: finding a source's recordings (globbing, generating the built-in orchard, importing
//! image folders), indexing them in parallel (one file per rayon task) and writing the source's
//! tables from the index alone.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use super::context::{Ctx, finish_table, stage_table};
use super::plan::{combined_key, config_hash};
use super::progress::{ProgressMode, Task};
use super::{RunError, node_err};
use crate::config::Node;
use crate::io::mcap_reader::{self, ReadError, ReadOptions, SessionIndex};
use crate::io::mcap_scan::Mode;
use crate::sim::config::OrchardConfig;
use crate::stages::folders::FoldersSourceConfig;
use crate::stages::mcap::{McapSourceConfig, OnCorrupt};
use crate::stages::{Operator, SourceSpec};
use crate::store::manifest::{self, Lost, LostPlace, SessionPart, TableRecord};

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

/// How the frames of a source's sessions are read.
pub(super) fn read_options_of(s: &SourceSpec) -> ReadOptions {
    match s {
        SourceSpec::Mcap(c) => read_options(c),
        SourceSpec::Folders(c) => folder_read_options(c),
    }
}

/// How the source `n` finds its recordings (`None`: `n` is not a source).
pub(super) fn spec_of(n: &Node) -> Option<SourceSpec> {
    match n.config.operator() {
        Ok(Operator::Source(s)) => Some(*s),
        _ => None,
    }
}

/// Run the source `n`: find (or import, or generate) its recordings, index them and write its
/// tables, unless its key is unchanged.
pub(super) fn run(cx: &mut Ctx<'_>, n: &Node, spec: &SourceSpec) -> Result<(), RunError> {
    match spec {
        SourceSpec::Mcap(c) => run_source(cx, n, c),
        SourceSpec::Folders(c) => run_folders(cx, n, c),
    }
}

fn folder_read_options(c: &FoldersSourceConfig) -> ReadOptions {
    ReadOptions {
        topics: crate::io::mcap_reader::Topics::default(),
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
    if cx.fresh(n, &key) && !imported(&import_dir).is_empty() && cx.load_session_keys(n) {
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

/// The marker `generate:` leaves in `out_dir`: for each session it recorded, what the session's
/// content depends on. A session is recorded again only when that changed or its file is gone,
/// so growing `sessions` records just the new ones, and an interrupted recording resumes.
const GENERATED_MARKER: &str = ".reachflow-generated.json";

/// What one generated session's content depends on (the standard orchard's entries are as they
/// were before configurations existed).
fn generated_entry(orchard: &OrchardConfig, frames: u32, seed: u64) -> serde_json::Value {
    let mut e = serde_json::json!({
        "frames": frames,
        "seed": seed,
        "simulator": crate::sim::SIMULATOR_VERSION
    });
    if !orchard.is_standard() {
        e["config"] = serde_json::to_value(orchard).unwrap_or_default();
    }
    e
}

/// The marker's sessions: file name → what its content depends on.
type Marker = serde_json::Map<String, serde_json::Value>;

/// One session `generate:` records.
struct Planned {
    orchard: OrchardConfig,
    /// Its number within its configuration.
    s: usize,
    frames: u32,
    /// Its file name in `out_dir`.
    file: String,
}

/// The sessions `g` records: `sessions` of each configuration of `configs`, in order.
fn generate_sessions(g: &crate::stages::mcap::Generate) -> Result<Vec<Planned>, String> {
    let counts = match g.total_frames {
        Some(t) => crate::sim::split_frames(t, g.sessions),
        None => vec![g.frames_per_session; g.sessions as usize],
    };
    let mut out = Vec::new();
    for spec in &g.configs {
        let orchard = OrchardConfig::resolve(spec).map_err(|e| e.to_string())?;
        for (s, &frames) in counts.iter().enumerate() {
            out.push(Planned {
                file: crate::sim::session_file_name(&orchard, s),
                orchard: orchard.clone(),
                s,
                frames,
            });
        }
    }
    Ok(out)
}

/// What `g` has recorded (its marker), every session it records, and the indexes of those it
/// still has to record: those whose configuration, frame count or seed changed, or whose file is
/// missing.
fn generate_plan(
    g: &crate::stages::mcap::Generate,
) -> Result<(Marker, Vec<Planned>, Vec<usize>), String> {
    let out = Path::new(&g.out_dir);
    let recorded: Marker = std::fs::read_to_string(out.join(GENERATED_MARKER))
        .ok()
        .and_then(|m| serde_json::from_str(&m).ok())
        .unwrap_or_default();
    let all = generate_sessions(g)?;
    let todo: Vec<usize> = (0..all.len())
        .filter(|&i| {
            let p = &all[i];
            recorded.get(&p.file) != Some(&generated_entry(&p.orchard, p.frames, g.seed))
                || !out.join(&p.file).is_file()
        })
        .collect();
    Ok((recorded, all, todo))
}

/// Whether the sessions `c`'s `generate:` still has to record fit on the disk of its `out_dir`,
/// at [`crate::sim::RECORDED_BYTES_PER_FRAME`]; the message has the estimate and the free space.
pub(super) fn generate_fits(c: &McapSourceConfig) -> Result<(), String> {
    let Some(g) = &c.generate else {
        return Ok(());
    };
    // A huge count is not planned session by session (a list of a billion entries).
    let (frames, sessions): (u64, u64) = if g.total_frames.is_none() && g.sessions > 100_000 {
        (
            u64::from(g.sessions) * u64::from(g.frames_per_session),
            u64::from(g.sessions),
        )
    } else {
        let (_, all, todo) = generate_plan(g)?;
        (
            todo.iter().map(|&i| u64::from(all[i].frames)).sum(),
            todo.len() as u64,
        )
    };
    let need = frames.saturating_mul(crate::sim::RECORDED_BYTES_PER_FRAME);
    let Some(free) = crate::store::disk::available(Path::new(&g.out_dir)) else {
        return Ok(());
    };
    if need <= free {
        return Ok(());
    }
    let h = crate::sql::human_bytes;
    let about = match need {
        u64::MAX => "more than 16 EiB".to_string(),
        n => format!("about {}", h(n)),
    };
    Err(format!(
        "`generate:` would record {sessions} sessions, {frames} frames, {about} into {} \
         ({} KB a frame), but its disk has {} free; lower `sessions`, `frames_per_session` or \
         `total_frames`, free space there, or record elsewhere (`out_dir`)",
        g.out_dir,
        crate::sim::RECORDED_BYTES_PER_FRAME / 1000,
        h(free)
    ))
}

fn source_files(
    n: &Node,
    c: &McapSourceConfig,
    progress: ProgressMode,
) -> Result<Vec<PathBuf>, RunError> {
    let mut files = glob_files(n, &c.paths)?;
    if let Some(g) = &c.generate {
        let out = Path::new(&g.out_dir);
        std::fs::create_dir_all(out)
            .map_err(|e| node_err(n, format!("cannot create {}: {e}", out.display())))?;
        let marker = out.join(GENERATED_MARKER);
        let (mut recorded, all, todo) = generate_plan(g).map_err(|e| node_err(n, e))?;
        let wanted: Vec<String> = all.iter().map(|p| p.file.clone()).collect();
        let extra = recorded.keys().any(|k| !wanted.contains(k));
        if !todo.is_empty() || extra || files.is_empty() {
            let task = Task::new(
                progress,
                &format!("{} generate", n.id),
                todo.iter().map(|&i| u64::from(all[i].frames)).sum(),
                "frames",
            );
            for &i in &todo {
                let p = &all[i];
                let name = &p.file;
                if out.join(name).is_file() {
                    eprintln!(
                        "[{}] {}: {name} is incomplete or was recorded with another \
                         configuration; recording it again",
                        n.id, g.out_dir
                    );
                }
                // Forgotten first: a recording cut short is recorded again.
                recorded.remove(name);
                write_marker(n, &marker, &recorded)?;
                crate::sim::record_session(out, &p.orchard, p.s, p.frames, g.seed, &|k| {
                    task.inc(k)
                })
                .map_err(|e| node_err(n, format!("cannot record the built-in sessions: {e}")))?;
                recorded.insert(name.clone(), generated_entry(&p.orchard, p.frames, g.seed));
            }
            // Sessions of an earlier, larger recording in `out_dir` (or of a configuration no
            // longer listed) are not part of this one.
            let earlier: Vec<String> = recorded.keys().cloned().collect();
            recorded.retain(|k, _| wanted.contains(k));
            let canon = |p: &Path| std::fs::canonicalize(p).ok();
            let kept: Vec<PathBuf> = wanted.iter().filter_map(|w| canon(&out.join(w))).collect();
            let out_canon = canon(out);
            for f in glob_files(n, &c.paths)? {
                let Some(fc) = canon(&f) else { continue };
                let stale = !kept.contains(&fc)
                    && fc.parent().map(Path::to_path_buf) == out_canon
                    && fc.file_name().is_some_and(|x| {
                        let x = x.to_string_lossy();
                        x.starts_with("session-") || earlier.iter().any(|e| *e == x)
                    });
                if stale {
                    let _ = std::fs::remove_file(&f);
                }
            }
            write_marker(n, &marker, &recorded)?;
            task.finish(&format!(
                "recorded {} of {} sessions into {}",
                todo.len(),
                all.len(),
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

fn write_marker(
    n: &Node,
    marker: &Path,
    recorded: &serde_json::Map<String, serde_json::Value>,
) -> Result<(), RunError> {
    let text = serde_json::to_string_pretty(recorded).unwrap_or_default();
    std::fs::write(marker, text + "\n")
        .map_err(|e| node_err(n, format!("cannot write {}: {e}", marker.display())))
}

pub(super) fn index_all(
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
        let (b, c, m, f) = idx.lost();
        l.bytes += b;
        l.chunks += c;
        l.messages += m;
        l.frames += f;
        for d in &idx.report.damage {
            l.places.push(LostPlace {
                file: idx.file.display().to_string(),
                offset: d.offset,
                bytes: d.bytes,
                records: d.records,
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
    if cx.fresh(n, &key) && cx.load_session_keys(n) {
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
    let mut staged = Vec::new();
    for (decl, batch) in n.outputs.iter().zip(batches) {
        staged.push((
            decl,
            stage_table(cx.run_dir(), n, decl, std::iter::once(batch))?,
        ));
    }
    // The tables and the manifest's record of them in one commit.
    let _commit = cx.commit()?;
    let mut tables = BTreeMap::new();
    for (decl, w) in staged {
        let rows = finish_table(n, w)?;
        tables.insert(decl.name.clone(), TableRecord::of(decl, rows));
    }
    let lost = source_lost(&indexes);
    if let Some(l) = &lost {
        report_lost(&n.id, l);
    }
    let parts = session_parts(n, &indexes, &inputs, &opts)?;
    cx.session_keys.insert(
        n.id.clone(),
        parts
            .iter()
            .map(|(s, p)| (s.clone(), p.key.clone()))
            .collect(),
    );
    cx.indexes.insert(n.id.clone(), Arc::new(indexes));
    cx.record(n, key, inputs, tables, start.elapsed().as_secs_f64(), lost)?;
    if let Some(rec) = cx.manifest.stages.get_mut(&n.id) {
        rec.sessions = parts;
    }
    cx.save()
}

/// Each session's own key: the build, how the source reads a recording (its topics, pairing
/// and damage handling, not where it finds or how it generates recordings: adding a path or a
/// generated session changes no other session's key), the session's name and its recording's
/// content (hashed here when `inputs` holds no content hash of it: a `folders` source keys its
/// image files, not the recording it imported them into).
fn session_parts(
    n: &Node,
    indexes: &[SessionIndex],
    inputs: &BTreeMap<String, String>,
    opts: &ReadOptions,
) -> Result<BTreeMap<String, SessionPart>, RunError> {
    let config = manifest::hash_bytes(format!("{}:{opts:?}", n.kind).as_bytes());
    let mut parts = BTreeMap::new();
    for idx in indexes {
        let hash = match inputs.get(&format!("file:{}", idx.file.display())) {
            Some(h) => h.clone(),
            None => manifest::hash_file(&idx.file).map_err(|e| RunError::Read {
                id: n.id.clone(),
                source: ReadError::Io {
                    file: idx.file.clone(),
                    source: e,
                },
            })?,
        };
        let of = BTreeMap::from([
            ("session".to_string(), idx.session.clone()),
            ("content".to_string(), hash),
        ]);
        let part = SessionPart {
            key: combined_key(&config, &of),
            file: idx.file.display().to_string(),
            ..SessionPart::default()
        };
        parts.insert(idx.session.clone(), part);
    }
    Ok(parts)
}

pub(super) fn report_lost(id: &str, l: &Lost) {
    eprintln!(
        "warning: source `{id}` lost input: {} bytes, {} chunks, {} messages, {} frames",
        l.bytes, l.chunks, l.messages, l.frames
    );
    for p in &l.places {
        let given_up = match (p.records, p.bytes) {
            (0, 0) => String::new(),
            (0, b) => format!(" ({b} bytes)"),
            (1, _) => " (1 record)".to_string(),
            (r, _) => format!(" ({r} records)"),
        };
        eprintln!("  {}: byte {}: {}{given_up}", p.file, p.offset, p.what);
    }
}
