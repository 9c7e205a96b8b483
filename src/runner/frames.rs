//! The frame pass: every frame stage rooted at one source, run together over its sessions.
//!
//! Frames stream from each session in partitions on a reading thread of their own, one
//! partition ahead of the stages; every frame of a partition is decoded once (in parallel) with
//! the union of what the stages need, and each stage turns the partition into rows, in
//! topological order, reading the rows its frame-stage inputs produced. Only the sessions for
//! which some stage is stale are read ([`sessions`]), and only stale stages write, a session's
//! partitions at a time; a stale stage's fresh ancestors are recomputed for the pass (they are
//! deterministic).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use datafusion::arrow::array::RecordBatch;
use rayon::prelude::*;

use super::context::{Ctx, commit_lock};
use super::plan::{root_source, to_compute};
use super::progress::Task;
use super::sessions::{self, SessionPlan};
use super::sources::{index_all, read_options_of, report_lost, spec_of};
use super::{RunError, node_err};
use crate::config::{Node, Pipeline};
use crate::geometry::SessionCalib;
use crate::io::frame::{self, Frame, Needs};
use crate::io::mcap_reader::{self, RawFrame, ReadError, ReadOptions, SessionIndex};
use crate::io::mcap_scan::Mode;
use crate::stages::{FrameStage, Operator, Partition, Role, StageContext};
use crate::store::manifest::{Lost, LostPlace};
use crate::store::parquet::TableWriter;
use crate::store::snapshot::CommitGuard;

/// Frames lost to damage during a pass (`on_corrupt: recover`).
#[derive(Default)]
struct PassLoss {
    frames: u64,
    places: Vec<LostPlace>,
}

/// Run one frame pass over `group` (the frame stages of one source, in order): over the
/// sessions for which some member is stale, the stale members and the ancestors whose rows they
/// read. Each session's partitions are moved into the tables and recorded as the session ends.
pub(super) fn run(cx: &mut Ctx<'_>, group: &[&Node]) -> Result<(), RunError> {
    let start = Instant::now();
    let cpu_start = super::cpu::process_cpu_time();
    let first = group[0];
    let no_source = || node_err(first, "has no source upstream");
    let root = root_source(cx.p, first).ok_or_else(no_source)?;
    let opts = read_options_of(&spec_of(root).ok_or_else(no_source)?);
    let plan = SessionPlan::of(cx, group, root);
    sessions::remove_gone(cx, group, &plan)?;
    if plan.is_fresh() {
        return sessions::finish(cx, group, &plan, 0.0);
    }
    let todo: BTreeMap<&str, &Vec<&Node>> = plan
        .sessions
        .iter()
        .filter(|(_, m)| !m.is_empty())
        .map(|(s, m)| (s.as_str(), m))
        .collect();
    let indexes = indexes_of(cx, root, &todo, &opts)?;
    let stale = plan.stale_members(group);
    let compute = to_compute(group, &stale);
    if let Some(url) = cx.opts.cluster.clone() {
        return run_on_cluster(
            cx,
            group,
            &plan,
            (&compute, &stale),
            (&todo, indexes.as_slice()),
            &url,
            start,
        );
    }
    let mut running = build_operators(cx.p, &compute, &stale, false)?;
    let needs = running
        .iter()
        .fold(Needs::default(), |a, r| a.union(r.cfg.needs()));
    let todo_indexes: Vec<&SessionIndex> = indexes
        .iter()
        .filter(|i| todo.contains_key(i.session.as_str()))
        .collect();
    let total: u64 = todo_indexes.iter().map(|i| i.frames.len() as u64).sum();
    let label: Vec<&str> = stale.iter().map(|n| n.id.as_str()).collect();
    let task = Task::new(cx.opts.progress, &label.join("+"), total, "frames");
    let mut lost = Lost::default();
    // Colour buffers of decoded frames, handed back by the stages to the decoding of the next
    // partitions.
    let spare: Mutex<Vec<Vec<u8>>> = Mutex::new(Vec::new());
    for idx in &todo_indexes {
        let here = todo[idx.session.as_str()];
        for r in running.iter_mut() {
            r.write_now = r.writer.is_some() && here.iter().any(|s| s.id == r.node.id);
        }
        let pass = SessionPass {
            root,
            idx,
            opts: &opts,
            needs,
            spare: &spare,
            task: &task,
        };
        let run_dir = cx.p.run_dir.clone();
        let (written, session_lost, _commit) = pass.run(&mut running, Some(&run_dir))?;
        if let Some(l) = &session_lost {
            lost.add(l);
        }
        sessions::record_session(cx, group, &idx.session, &written, session_lost)?;
    }
    // The tables' writers finish first, so that the pass's figures (and the stages' recorded
    // seconds, the same wall time) include their last row groups and footers.
    for r in running {
        if let Some(w) = r.writer {
            w.finish().map_err(|source| RunError::Table {
                id: r.node.id.clone(),
                source,
            })?;
        }
    }
    let kept = plan.sessions.len() - todo.len();
    let figures = super::PassFigures {
        stages: label.iter().map(|s| s.to_string()).collect(),
        frames: total,
        seconds: start.elapsed().as_secs_f64(),
        cpu_seconds: cpu_start
            .zip(super::cpu::process_cpu_time())
            .map(|(a, b)| b.saturating_sub(a).as_secs_f64()),
    };
    let cpu = figures
        .cpu_ms_per_frame()
        .map(|ms| format!(", {ms:.1} ms CPU a frame"))
        .unwrap_or_default();
    task.finish(&format!(
        "{total} frames{cpu}; {} of {} sessions processed, {kept} unchanged",
        todo.len(),
        plan.sessions.len()
    ));
    if lost.any() {
        report_lost(&root.id, &lost);
    }
    let seconds = figures.seconds;
    cx.passes.push(figures);
    sessions::finish(cx, group, &plan, seconds)
}

/// The pass on a Ballista cluster: one partition per session to process, each run by an
/// executor ([`run_session`]), which stages the session's partitions; here each session's staged
/// partitions move into the tables and the session is recorded, in one commit.
fn run_on_cluster(
    cx: &mut Ctx<'_>,
    group: &[&Node],
    plan: &SessionPlan<'_>,
    (compute, stale): (&[&Node], &[&Node]),
    (todo, indexes): (&BTreeMap<&str, &Vec<&Node>>, &[SessionIndex]),
    url: &str,
    start: Instant,
) -> Result<(), RunError> {
    let cwd = std::env::current_dir().unwrap_or_default();
    let pipeline_file = std::fs::canonicalize(&cx.p.file).unwrap_or_else(|_| cx.p.file.clone());
    let work: Vec<SessionWork> = indexes
        .iter()
        .filter_map(|idx| {
            let here = todo.get(idx.session.as_str())?;
            Some(SessionWork {
                pipeline_file: pipeline_file.clone(),
                cwd: cwd.clone(),
                compute: compute.iter().map(|n| n.id.clone()).collect(),
                write: here.iter().map(|n| n.id.clone()).collect(),
                session: idx.session.clone(),
                file: idx.file.clone(),
            })
        })
        .collect();
    let frames: u64 = indexes
        .iter()
        .filter(|i| todo.contains_key(i.session.as_str()))
        .map(|i| i.frames.len() as u64)
        .sum();
    let label: Vec<&str> = stale.iter().map(|n| n.id.as_str()).collect();
    let task = Task::new(
        cx.opts.progress,
        &format!("{} on {url}", label.join("+")),
        work.len() as u64,
        "sessions",
    );
    let done = super::cluster::run_sessions(url, work).map_err(|what| {
        node_err(
            group[0],
            format!("the cluster at {url} did not finish the pass: {what}"),
        )
    })?;
    let mut lost = Lost::default();
    for d in done {
        let written: Vec<(&Node, u64)> = d
            .written
            .iter()
            .filter_map(|(id, rows)| group.iter().find(|n| &n.id == id).map(|n| (*n, *rows)))
            .collect();
        if let Some(l) = &d.lost {
            lost.add(l);
        }
        // The executor's staged partitions and the manifest's record of them in one commit.
        let _commit = cx.commit()?;
        for (id, dir) in &d.staged {
            let n = group.iter().find(|n| &n.id == id).ok_or_else(|| {
                node_err(group[0], format!("the cluster wrote unknown stage `{id}`"))
            })?;
            let decl = n
                .outputs
                .first()
                .ok_or_else(|| node_err(n, "declares no table"))?;
            TableWriter::commit_staged(cx.run_dir(), decl, &d.session, dir).map_err(|source| {
                RunError::Table {
                    id: n.id.clone(),
                    source,
                }
            })?;
        }
        sessions::record_session(cx, group, &d.session, &written, d.lost)?;
        task.inc(1);
    }
    task.finish(&format!(
        "{frames} frames; {} of {} sessions processed on the cluster, {} unchanged",
        todo.len(),
        plan.sessions.len(),
        plan.sessions.len() - todo.len()
    ));
    if lost.any()
        && let Some(root) = root_source(cx.p, group[0])
    {
        report_lost(&root.id, &lost);
    }
    sessions::finish(cx, group, plan, start.elapsed().as_secs_f64())
}

/// One session of a frame pass, as a cluster's executor is given it.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct SessionWork {
    /// The pipeline file (absolute), loaded again by the executor.
    pub pipeline_file: PathBuf,
    /// The working directory of the run, which the pipeline's relative paths are relative to.
    pub cwd: PathBuf,
    /// The frame stages to run, in order (the stale ones and the ancestors they read).
    pub compute: Vec<String>,
    /// The frame stages whose partitions of the session are written.
    pub write: Vec<String>,
    /// The session.
    pub session: String,
    /// Its recording.
    pub file: PathBuf,
}

/// What an executor made of one session: the partitions it moved into the tables (stage id and
/// rows, in pass order) and the frames it lost to damage.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct SessionDone {
    /// The session.
    pub session: String,
    /// Stage id and rows, per written stage.
    pub written: Vec<(String, u64)>,
    /// Stage id and the folder holding its staged partition of the session, per written stage:
    /// the run moves them into the tables ([`TableWriter::commit_staged`]) as it records the
    /// session.
    pub staged: Vec<(String, PathBuf)>,
    /// Frames lost (`on_corrupt: recover`).
    pub lost: Option<Lost>,
}

/// Run one session of a frame pass where a cluster's executor runs it: load the pipeline, index
/// the recording, run the stages and stage the written partitions under `<run>/.tmp/` for the
/// submitting run to commit (a retried task stages afresh; only the result received is
/// committed).
#[cfg(feature = "cluster")]
pub fn run_session(work: &SessionWork) -> Result<SessionDone, RunError> {
    let here = std::env::current_dir().unwrap_or_default();
    let same = |a: &std::path::Path, b: &std::path::Path| {
        std::fs::canonicalize(a).ok() == std::fs::canonicalize(b).ok()
    };
    if !same(&here, &work.cwd) {
        return Err(RunError::Node {
            role: "stage",
            id: work.compute.first().cloned().unwrap_or_default(),
            what: format!(
                "this executor runs in {}, the run in {}: start executors in the run's working \
                 folder (the pipeline's paths are relative to it), on shared storage at the same \
                 path",
                here.display(),
                work.cwd.display()
            ),
        });
    }
    let p = crate::config::load(&work.pipeline_file).map_err(|e| RunError::Node {
        role: "stage",
        id: work.compute.first().cloned().unwrap_or_default(),
        what: format!(
            "the executor cannot load {}: {e}",
            work.pipeline_file.display()
        ),
    })?;
    let mut compute: Vec<&Node> = Vec::new();
    for id in &work.compute {
        let n = p.node(id).ok_or_else(|| RunError::Node {
            role: "stage",
            id: id.clone(),
            what: format!(
                "is not in {} as the executor reads it",
                work.pipeline_file.display()
            ),
        })?;
        compute.push(n);
    }
    let first = *compute.first().ok_or_else(|| RunError::Node {
        role: "stage",
        id: String::new(),
        what: "a session was given no stage to run".into(),
    })?;
    let no_source = || node_err(first, "has no source upstream");
    let root = root_source(&p, first).ok_or_else(no_source)?;
    let opts = read_options_of(&spec_of(root).ok_or_else(no_source)?);
    let quiet = super::ProgressMode::Quiet;
    let indexes = index_all(root, std::slice::from_ref(&work.file), &opts, quiet)?;
    let idx = indexes
        .iter()
        .find(|i| i.session == work.session)
        .ok_or_else(|| {
            node_err(
                root,
                format!(
                    "{} no longer holds session `{}`",
                    work.file.display(),
                    work.session
                ),
            )
        })?;
    let stale: Vec<&Node> = compute
        .iter()
        .copied()
        .filter(|n| work.write.contains(&n.id))
        .collect();
    let mut running = build_operators(&p, &compute, &stale, true)?;
    for r in running.iter_mut() {
        r.write_now = r.writer.is_some();
    }
    let needs = running
        .iter()
        .fold(Needs::default(), |a, r| a.union(r.cfg.needs()));
    let task = Task::new(quiet, "", 0, "frames");
    let spare: Mutex<Vec<Vec<u8>>> = Mutex::new(Vec::new());
    let pass = SessionPass {
        root,
        idx,
        opts: &opts,
        needs,
        spare: &spare,
        task: &task,
    };
    let (written, lost, _) = pass.run(&mut running, None)?;
    let mut staged = Vec::new();
    for r in running.iter_mut() {
        if let Some(w) = r.writer.take() {
            let dir = w.into_staged().map_err(|source| RunError::Table {
                id: r.node.id.clone(),
                source,
            })?;
            staged.push((r.node.id.clone(), dir));
        }
    }
    Ok(SessionDone {
        session: idx.session.clone(),
        written: written
            .into_iter()
            .map(|(n, rows)| (n.id.clone(), rows))
            .collect(),
        staged,
        lost,
    })
}

/// The indexes of the source `root` holding (at least) the sessions of `todo`: the source's own
/// when it ran in this run, else those of the sessions' recordings, indexed now.
fn indexes_of(
    cx: &Ctx<'_>,
    root: &Node,
    todo: &BTreeMap<&str, &Vec<&Node>>,
    opts: &ReadOptions,
) -> Result<Arc<Vec<SessionIndex>>, RunError> {
    if let Some(i) = cx.indexes.get(&root.id) {
        return Ok(i.clone());
    }
    let files: Vec<PathBuf> = cx
        .manifest
        .stages
        .get(&root.id)
        .map(|r| {
            r.sessions
                .iter()
                .filter(|(s, _)| todo.contains_key(s.as_str()))
                .map(|(_, p)| PathBuf::from(&p.file))
                .collect()
        })
        .unwrap_or_default();
    Ok(Arc::new(index_all(root, &files, opts, cx.opts.progress)?))
}

/// Build the operators of `compute` (in order), with a table writer for each stale one.
fn build_operators<'n>(
    p: &Pipeline,
    compute: &[&'n Node],
    stale: &[&Node],
    staged: bool,
) -> Result<Vec<Running<'n>>, RunError> {
    let mut running: Vec<Running<'_>> = Vec::new();
    for &n in compute {
        let Operator::Frame(cfg) = n.config.operator().map_err(|e| node_err(n, e))? else {
            return Err(node_err(n, "is not a frame stage"));
        };
        let decl = n
            .outputs
            .first()
            .ok_or_else(|| node_err(n, "declares no table"))?;
        let writer = match stale.iter().any(|s| s.id == n.id) {
            true => {
                let w = match staged {
                    true => TableWriter::staged(&p.run_dir, decl),
                    false => TableWriter::partitions(&p.run_dir, decl),
                };
                Some(w.map_err(|source| RunError::Table {
                    id: n.id.clone(),
                    source,
                })?)
            }
            false => None,
        };
        let (upstream, upstream_ids) = upstream_positions(p, n, &running)?;
        running.push(Running {
            ctx: StageContext {
                run_dir: p.run_dir.clone(),
                id: n.id.clone(),
            },
            node: n,
            cfg,
            writer,
            write_now: false,
            upstream,
            upstream_ids,
        });
    }
    Ok(running)
}

/// Where in `running` the frame-stage inputs of `n` are, and their ids.
fn upstream_positions(
    p: &Pipeline,
    n: &Node,
    running: &[Running<'_>],
) -> Result<(Vec<usize>, Vec<String>), RunError> {
    let mut upstream = Vec::new();
    let mut ids = Vec::new();
    for u in &n.upstream {
        match running.iter().position(|r| &r.node.id == u) {
            Some(i) => {
                upstream.push(i);
                ids.push(u.clone());
            }
            None if p.node(u).is_some_and(|m| m.role == Role::Frame) => {
                return Err(node_err(
                    n,
                    format!(
                        "input `{u}` reads another source; a frame stage's inputs must all come \
                         from one source"
                    ),
                ));
            }
            None => {}
        }
    }
    Ok((upstream, ids))
}

/// One session streamed through the pass.
struct SessionPass<'a> {
    root: &'a Node,
    idx: &'a SessionIndex,
    opts: &'a ReadOptions,
    needs: Needs,
    spare: &'a Mutex<Vec<Vec<u8>>>,
    task: &'a Task,
}

/// The stages whose partitions of a session were written, with their rows, in pass order.
type Written<'n> = Vec<(&'n Node, u64)>;

impl SessionPass<'_> {
    /// Stream the session through `running` and move the written partitions into their
    /// tables: each written stage with its rows, and the frames lost to damage.
    /// The partitions move in a commit of the run at `commit_in`, which is returned for the
    /// caller to hold while it records the session (none: an executor's staged writers).
    fn run<'n>(
        &self,
        running: &mut [Running<'n>],
        commit_in: Option<&Path>,
    ) -> Result<(Written<'n>, Option<Lost>, Option<CommitGuard>), RunError> {
        let mut loss = PassLoss::default();
        self.stream(running, &mut loss)?;
        let (written, commit) = close_session(running, &self.idx.session, commit_in)?;
        let lost = (loss.frames > 0).then(|| Lost {
            frames: loss.frames,
            places: loss.places,
            ..Lost::default()
        });
        Ok((written, lost, commit))
    }

    /// Stream the session's frames through `running`. Reading and decoding run on a thread of
    /// their own, one partition ahead of the stages: the MCAP walk and its chunk decompression
    /// are serial, and on the main thread they left the cores idle for an eighth of the pass.
    /// `sync_channel(1)` bounds what is read ahead to one decoded partition (besides the one
    /// being decoded).
    fn stream(&self, running: &mut [Running<'_>], loss: &mut PassLoss) -> Result<(), RunError> {
        let session: Arc<str> = self.idx.session.as_str().into();
        let calib = self.idx.calib();
        let (tx, rx) = std::sync::mpsc::sync_channel::<Decoded>(1);
        let mut failure: Option<RunError> = None;
        let streamed = std::thread::scope(|scope| {
            let reader = scope.spawn(|| self.read(&session, tx));
            for batch in rx.iter() {
                let n = batch.places.len() as u64;
                let here = (self.root, self.idx, self.opts);
                let stepped =
                    run_partition(batch, here, (&session, &calib), running, loss, self.spare);
                if let Err(e) = stepped {
                    failure = Some(e);
                    break;
                }
                self.task.inc(n);
            }
            // Dropping the receiver (on an error) stops the reader at its next partition.
            drop(rx);
            reader.join()
        });
        if let Some(e) = failure {
            return Err(e);
        }
        let read_err = |source| RunError::Read {
            id: self.root.id.clone(),
            source,
        };
        let streamed = streamed.map_err(|_| {
            read_err(ReadError::Corrupt {
                file: self.idx.file.clone(),
                offset: 0,
                what: "the reading thread stopped unexpectedly".into(),
            })
        })?;
        streamed.map_err(read_err)
    }

    /// The reading thread: stream the session's raw frames, decode them a partition at a time
    /// and send the partitions. The sender moves in, so the stages' loop ends with it.
    fn read(
        &self,
        session: &Arc<str>,
        tx: std::sync::mpsc::SyncSender<Decoded>,
    ) -> Result<(), ReadError> {
        let psize = partition_size();
        let mut buf: Vec<RawFrame> = Vec::with_capacity(psize);
        let send = |buf: &mut Vec<RawFrame>| -> Result<(), String> {
            let batch = decode_partition(session, buf, self.needs, self.spare);
            buf.clear();
            tx.send(batch).map_err(|_| "stopped".to_string())
        };
        let streamed = mcap_reader::stream_frames(self.idx, self.opts.mode, &mut |raw| {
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
    }
}

/// The session is complete: close the files written for it (which also frees their buffered
/// row groups), then, in a commit of the run at `commit_in` (when given), move them into their
/// tables. Returns each written member with its rows, and the commit, for the caller to hold
/// until the manifest records the session.
fn close_session<'n>(
    running: &mut [Running<'n>],
    session: &str,
    commit_in: Option<&Path>,
) -> Result<(Written<'n>, Option<CommitGuard>), RunError> {
    let mut written = Vec::new();
    for r in running.iter_mut().filter(|r| r.write_now) {
        if let Some(w) = r.writer.as_mut() {
            let rows = w
                .close_session_files(session)
                .map_err(|source| RunError::Table {
                    id: r.node.id.clone(),
                    source,
                })?;
            written.push((r.node, rows));
        }
    }
    let commit = commit_in.map(commit_lock).transpose()?;
    for r in running.iter_mut().filter(|r| r.write_now) {
        if let Some(w) = r.writer.as_mut() {
            w.commit_session(session)
                .map_err(|source| RunError::Table {
                    id: r.node.id.clone(),
                    source,
                })?;
        }
    }
    Ok((written, commit))
}

/// How many frames are decoded and processed together.
fn partition_size() -> usize {
    (rayon::current_num_threads() * 4).clamp(8, 64)
}

/// A frame stage of a frame group while it runs: its configuration, its writer (when its table
/// is stale) and where its inputs are.
struct Running<'n> {
    ctx: StageContext,
    node: &'n Node,
    cfg: Box<dyn FrameStage>,
    writer: Option<TableWriter>,
    /// Whether its rows of the current session are written (it is stale for the session).
    write_now: bool,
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
    spare: &Mutex<Vec<Vec<u8>>>,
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
    (session, calib): (&Arc<str>, &SessionCalib),
    running: &mut [Running<'_>],
    loss: &mut PassLoss,
    spare: &Mutex<Vec<Vec<u8>>>,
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
                loss.frames += 1;
                loss.places.push(LostPlace {
                    file: idx.file.display().to_string(),
                    offset,
                    bytes: 0,
                    records: 0,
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
    let mut outputs: Vec<RecordBatch> = Vec::with_capacity(running.len());
    for r in running.iter_mut() {
        let upstream: Vec<&RecordBatch> = r.upstream.iter().map(|&i| &outputs[i]).collect();
        let part = Partition {
            session,
            frames: &frames,
            upstream: &upstream,
            upstream_ids: &r.upstream_ids,
            calib,
        };
        let batch = r
            .cfg
            .run(&part, &r.node.outputs[0].schema, &r.ctx)
            .map_err(|e| node_err(r.node, format!("{e} (in {})", idx.file.display())))?;
        if let Some(w) = r.writer.as_mut().filter(|_| r.write_now) {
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
