//! The command line: argument parsing, the commands, and the one place exit codes are decided.
//!
//! Exit codes (docs/design.md §9): 0 ok, 1 failed, 2 usage or config error, 3 finished but input was
//! lost (a corrupt log recovered in part). A closed stdout (`| head`) counts as success.

mod inspect;
mod predict;

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use clap::{Parser, Subcommand};

use crate::config::{self, ConfigError};
use crate::runner::{self, ProgressMode, RunOptions};
use crate::sql::Format;
use crate::stages;

/// Exit code: success.
pub const EXIT_OK: i32 = 0;
/// Exit code: the work failed.
pub const EXIT_FAILED: i32 = 1;
/// Exit code: bad usage or an invalid pipeline file.
pub const EXIT_USAGE: i32 = 2;
/// Exit code: finished, but input was lost to corruption.
pub const EXIT_INPUT_LOST: i32 = 3;

#[derive(Parser, Debug)]
#[command(
    name = "reachflow",
    version = concat!(env!("CARGO_PKG_VERSION"), " (build ", env!("REACHFLOW_BUILD_ID"), ")"),
    about = "Recorded orchard RGB-D sessions → columnar datasets → which apples an arm can reach",
    long_about = "reachflow turns recorded RGB-D sessions (ROS 2 MCAP) into Parquet tables through \
declarative pipeline stages, and lets you query every table with SQL.\n\n\
Start with:  reachflow run pipelines/quickstart.yaml\n\
Then:        reachflow sql --run runs/quickstart -f queries/frames_per_session.sql",
    after_help = "Exit codes: 0 ok, 1 failed, 2 usage or config error, 3 finished but input was lost."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a pipeline: read its sources, run its stages, write tables under its run directory.
    Run {
        /// The pipeline file (YAML).
        pipeline: PathBuf,
        /// Re-run every stage, even those whose config and inputs are unchanged.
        #[arg(long)]
        force: bool,
        /// Progress display: bars on a terminal, log lines otherwise (`auto`), always log
        /// lines, or nothing.
        #[arg(long, value_enum, default_value = "auto")]
        progress: ProgressArg,
        /// Run the frame passes on the Ballista cluster whose scheduler is at df://HOST:PORT
        /// (started with `reachflow cluster scheduler`): one task per session. Its executors
        /// must see the recordings and the run directory at the same paths, in the same
        /// working folder.
        #[arg(long, value_name = "df://HOST:PORT")]
        cluster: Option<String>,
    },
    /// Score candidates that arrive outside a pipeline with a saved model: reads a Parquet, CSV
    /// (with a header) or NDJSON file with the model's feature columns (and optionally
    /// `candidate_id`), or NDJSON on stdin, and writes `candidate_id, p_reachable, keep`.
    Predict {
        /// The model file (forest JSON, e.g. <run>/_models/filter_eval.json).
        model: PathBuf,
        /// The candidates' file; none or `-` reads NDJSON from stdin.
        input: Option<PathBuf>,
        /// Keep a candidate when p_reachable ≥ this.
        #[arg(long, default_value_t = 0.5)]
        threshold: f64,
        /// The model's feature columns, in its order, comma-separated (default: the featurize
        /// stage's 9).
        #[arg(long, value_delimiter = ',')]
        features: Option<Vec<String>>,
        /// Output format.
        #[arg(long, value_enum, default_value = "csv")]
        format: Format,
        /// Write to this file instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Work with a saved reachability model (a filter_eval experiment's
    /// <run>/_models/<id>.json).
    Model {
        #[command(subcommand)]
        action: ModelAction,
    },
    /// Start a node of a Ballista cluster (reachflow's own binary, so every node knows the
    /// pipeline kinds): one scheduler, and executors on the machines that run sessions. Needs a
    /// binary built with `--features cluster`.
    Cluster {
        #[command(subcommand)]
        node: ClusterNode,
    },
    /// Check pipeline files without reading data: keys, types, kinds, inputs, cycles, columns.
    Validate {
        /// Pipeline files to check.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// List the source, stage and experiment kinds with their config fields.
    Stages {
        /// Show only this kind.
        kind: Option<String>,
        /// Print the pipeline JSON Schema instead (as committed in schemas/pipeline.schema.json).
        #[arg(long)]
        json_schema: bool,
    },
    /// Run SQL over a run's tables (DataFusion dialect); every table is registered by name.
    Sql {
        /// The run directory, or a pipeline file (its run directory). Default: the most recently
        /// updated run under runs/.
        #[arg(long)]
        run: Option<PathBuf>,
        /// Read the query from this file (for example queries/frames_per_session.sql).
        #[arg(short = 'f', long = "file", conflicts_with = "query")]
        file: Option<PathBuf>,
        /// The query.
        #[arg(required_unless_present = "file")]
        query: Option<String>,
        /// Output format.
        #[arg(long, value_enum, default_value = "table")]
        format: Format,
        /// Write the result to this file instead of stdout.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Run the query on the Ballista cluster whose scheduler is at df://HOST:PORT; its
        /// executors read the run's files at the same paths.
        #[arg(long, value_name = "df://HOST:PORT")]
        cluster: Option<String>,
        /// Stop the query after this many seconds (exit 1). Default: no limit.
        #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
        timeout: Option<std::time::Duration>,
        /// Bytes DataFusion's memory pool may hold (sorts, joins and aggregations spill to disk,
        /// then fail with exit 1), e.g. 4GiB or 500MB. Default: half the machine's memory. On a
        /// cluster, each executor's own --memory-limit applies instead.
        #[arg(long, value_name = "BYTES", value_parser = parse_bytes)]
        memory_limit: Option<u64>,
    },
    /// Export one table of a run as Parquet, CSV or NDJSON files for other tools (pandas,
    /// polars, DuckDB, Spark). The same is possible in SQL: `COPY (SELECT …) TO 'dir/' STORED AS
    /// PARQUET`.
    Export {
        /// The run directory, or a pipeline file (its run directory).
        run: PathBuf,
        /// The table to export (as `reachflow sql` names it).
        #[arg(long)]
        table: String,
        /// File format.
        #[arg(long, value_enum, default_value = "parquet")]
        format: ExportFormat,
        /// Write Hive-style folders `COL=value/` by this column (it is then left out of the
        /// files, as Hive readers expect).
        #[arg(long)]
        partition_by: Option<String>,
        /// The output directory (created; files in it are replaced).
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a run's report into RUN/report/: index.html (reads offline) with the learning
    /// curves, Table 1 (also as table1.md and table1.csv, the paper's numbers beside ours), the
    /// workspace envelope, a qualitative frame, perception against ground truth, the label
    /// reasons and the filter's threshold sweep, every figure as PNG and SVG. Sections whose
    /// stages the run lacks are listed as missing. A pipeline's `report:` section does the same
    /// after every `reachflow run`.
    Report {
        /// The run directory, or a pipeline file (its run directory).
        run: PathBuf,
    },
    /// Describe an MCAP file: topics, message counts, schemas, encodings, time range, damage.
    Inspect {
        /// The MCAP file.
        file: PathBuf,
    },
    /// Record simulated orchard sessions (Kinect v2 colour + depth, calibration, /tf_static and
    /// /sim/apples ground truth) as ROS 2 MCAP files, one per session. Prints frames/s.
    Simulate {
        /// Number of sessions.
        #[arg(long, default_value_t = 1)]
        sessions: u32,
        /// Frames per session.
        #[arg(long, default_value_t = 60)]
        frames_per_session: u32,
        /// Seed; the same seed gives byte-identical files.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// The orchard configuration: a built-in name (`standard`; `young_narrow`: young trees
        /// in a narrow wall; `tall_dense`: a tall dense wall; `varying_distance`: a wall at
        /// varying distance) or a YAML file of its parameters (docs in `reachflow::sim::config`).
        #[arg(long, default_value = "standard", value_name = "NAME|FILE")]
        config: String,
        /// `mcap`: one ROS 2 bag per session; `folders`: the Kinect image-folder layout (colour
        /// BMP + depth PNG per frame, calibration YAML), as `reachflow import` reads it.
        #[arg(long, value_enum, default_value = "mcap")]
        layout: Layout,
    },
    /// Record Kinect image folders (colour BMP + 16-bit depth PNG pairs and calibration YAML)
    /// into ROS 2 MCAP, one file per session, losslessly.
    Import {
        /// Colour files with `{session}` and `{frame}` captures, e.g. 'kinect/{session}/rgb_{frame}.bmp'.
        #[arg(long)]
        rgb: String,
        /// Depth files with the same captures, e.g. 'kinect/{session}/depth_{frame}.png'.
        #[arg(long)]
        depth: String,
        /// Colour calibration (ROS camera_calibration or OpenCV YAML).
        #[arg(long)]
        rgb_calibration: PathBuf,
        /// Depth calibration (ROS camera_calibration or OpenCV YAML).
        #[arg(long)]
        depth_calibration: PathBuf,
        /// Time between frames in ms (folders carry no stamps).
        #[arg(long, default_value_t = 1000.0 / 15.0)]
        frame_period_ms: f64,
        /// Output folder for the MCAP files.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Layout {
    Mcap,
    Folders,
}

/// What `reachflow model` does.
#[derive(Debug, Subcommand)]
enum ModelAction {
    /// Write the model for another runtime: `--format onnx` writes an ONNX-ML
    /// TreeEnsembleClassifier (input `features`: float32 [N, d] in the model's feature order;
    /// outputs `label`: int64 [N] and `probabilities`: float32 [N, 2]), which onnxruntime (C++,
    /// Python) and tract load. The feature names and reachflow's version are in its metadata.
    Export {
        /// The model file (forest JSON).
        model: PathBuf,
        /// The format to write.
        #[arg(long, value_enum, default_value = "onnx")]
        format: ModelFormat,
        /// The file to write.
        #[arg(long)]
        out: PathBuf,
        /// The model's feature columns, in its order, comma-separated (default: the featurize
        /// stage's 9, f_x,f_y,f_z,f_norm,f_azimuth,f_elevation,f_sigma_z,f_bbox_area,f_d_local;
        /// give the experiment's `features` if it chose others).
        #[arg(long, value_delimiter = ',')]
        features: Option<Vec<String>>,
    },
}

/// A model file format `reachflow model export` writes.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ModelFormat {
    /// ONNX with the ai.onnx.ml operators (opset 3).
    Onnx,
}

/// A node of a Ballista cluster.
#[derive(Debug, Subcommand)]
enum ClusterNode {
    /// The scheduler: takes `reachflow run --cluster` and `reachflow sql --cluster` jobs and
    /// hands their tasks to executors. Ballista has no authentication: bind it to a private
    /// address.
    Scheduler {
        /// Where it listens.
        #[arg(long, default_value = "127.0.0.1:50050", value_name = "HOST:PORT")]
        bind: std::net::SocketAddr,
        /// Seconds without word from an executor after which it is taken for dead and its
        /// tasks run on another. Executors report every 5 s, busy or not (and every
        /// `--heartbeat` seconds besides), so keep this a few reports long.
        #[arg(long, default_value_t = 180, value_name = "SECONDS")]
        executor_timeout: u64,
    },
    /// An executor: runs tasks (a session of a frame pass, a part of a query) for a
    /// scheduler. Start it in the working folder of the runs it serves, on storage that holds
    /// their recordings and run directories at the same paths.
    Executor {
        /// The scheduler's address.
        #[arg(long, default_value = "127.0.0.1:50050", value_name = "HOST:PORT")]
        scheduler: String,
        /// Where it serves task results to the scheduler and clients.
        #[arg(long, default_value = "127.0.0.1:50051", value_name = "HOST:PORT")]
        bind: std::net::SocketAddr,
        /// Tasks it runs at once (default: one; a session's stages use every core).
        #[arg(long, default_value_t = 1, value_name = "N")]
        concurrency: usize,
        /// Bytes its query memory pool may hold, e.g. 8GiB (default: Ballista's).
        #[arg(long, value_name = "BYTES", value_parser = parse_bytes)]
        memory_limit: Option<u64>,
        /// Folder for its scratch files (default: a folder under the system's temp folder).
        #[arg(long, value_name = "DIR")]
        work_dir: Option<PathBuf>,
        /// Seconds between its heartbeats to the scheduler.
        #[arg(long, default_value_t = 5, value_name = "SECONDS")]
        heartbeat: u64,
    },
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ProgressArg {
    Auto,
    Lines,
    Quiet,
}

/// Entry point of the binary; returns the process exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_USAGE } else { EXIT_OK };
            let _ = e.print();
            return code;
        }
    };
    // Last line of defence: a bug anywhere becomes exit code 1 with a message, not a crash.
    let outcome = match std::panic::catch_unwind(|| dispatch(cli)) {
        Ok(r) => r,
        Err(_) => {
            eprintln!(
                "error: internal error (a bug in reachflow); please report it with the command and input"
            );
            return EXIT_FAILED;
        }
    };
    match outcome {
        Ok(code) => code,
        Err(e) => {
            if is_broken_pipe(&e) {
                return EXIT_OK;
            }
            if let Some(ConfigError::Invalid(d)) = e.downcast_ref::<ConfigError>() {
                eprint!("{d}");
                return EXIT_USAGE;
            }
            let busy = matches!(
                e.downcast_ref::<runner::RunError>(),
                Some(runner::RunError::Busy { .. } | runner::RunError::NoRoom { .. })
            );
            let code = if e.downcast_ref::<ConfigError>().is_some()
                || e.downcast_ref::<UsageError>().is_some()
                || busy
            {
                EXIT_USAGE
            } else {
                EXIT_FAILED
            };
            eprintln!("error: {}", chain_message(&e));
            code
        }
    }
}

/// The error and its causes as one line, `a: b: c`, leaving out a cause whose text the message
/// already carries (library errors name their source in their own message).
fn chain_message(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

/// A usage problem found after argument parsing (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct UsageError(String);

fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

fn dispatch(cli: Cli) -> Result<i32> {
    match cli.command {
        Command::Run {
            pipeline,
            force,
            progress,
            cluster,
        } => cmd_run(&pipeline, force, progress, cluster),
        Command::Cluster { node } => cmd_cluster(node),
        Command::Model { action } => cmd_model(action),
        Command::Predict {
            model,
            input,
            threshold,
            features,
            format,
            out,
        } => predict::run(
            &model,
            input.as_deref(),
            &features.unwrap_or_else(stages::learn_input::default_features),
            threshold,
            format,
            out.as_deref(),
        ),
        Command::Validate { files } => cmd_validate(&files),
        Command::Stages { kind, json_schema } => cmd_stages(kind.as_deref(), json_schema),
        Command::Report { run } => {
            let dir = run_dir_of(&run)?;
            let manifest = read_manifest(&dir)?;
            // The title from the pipeline's `report:` section, if its file is still where the
            // run was started from.
            let pipeline_file = Path::new(&manifest.pipeline_file);
            let title = pipeline_file
                .is_file()
                .then(|| config::load(pipeline_file).ok())
                .flatten()
                .filter(|p| p.run_dir.canonicalize().ok() == dir.canonicalize().ok())
                .and_then(|p| p.report)
                .and_then(|r| r.title);
            let w = crate::report::write(&dir, title.as_deref()).map_err(|e| anyhow!(e))?;
            for f in &w.files {
                println!("{}", f.display());
            }
            println!("{}", w.index.display());
            for m in &w.missing {
                eprintln!("not in this run: {m}");
            }
            eprintln!(
                "wrote {} sections, {} files; open {}",
                w.sections.len(),
                w.files.len() + 1,
                w.index.display()
            );
            Ok(EXIT_OK)
        }
        Command::Export {
            run,
            table,
            format,
            partition_by,
            out,
        } => cmd_export(&run, &table, format, partition_by.as_deref(), &out),
        Command::Sql {
            run,
            file,
            query,
            format,
            out,
            cluster,
            timeout,
            memory_limit,
        } => cmd_sql(
            cluster.as_deref(),
            crate::sql::Limits {
                timeout,
                memory: memory_limit.or_else(crate::sql::default_memory),
                fix: crate::sql::Fix::Options,
            },
            run.as_deref(),
            file.as_deref(),
            query.as_deref(),
            format,
            out.as_deref(),
        ),
        Command::Inspect { file } => inspect::run(&file),
        Command::Simulate {
            sessions,
            frames_per_session,
            seed,
            out,
            config,
            layout,
        } => cmd_simulate(sessions, frames_per_session, seed, &out, &config, layout),
        Command::Import {
            rgb,
            depth,
            rgb_calibration,
            depth_calibration,
            frame_period_ms,
            out,
        } => {
            let spec = crate::io::folders::FolderSpec {
                rgb,
                depth,
                rgb_calibration,
                depth_calibration,
                frame_period_ms,
                arm_translation_m: crate::sim::ARM_T,
            };
            cmd_import(&spec, &out)
        }
    }
}

fn cmd_model(action: ModelAction) -> Result<i32> {
    let ModelAction::Export {
        model,
        format: ModelFormat::Onnx,
        out,
        features,
    } = action;
    let forest = crate::learn::forest::Forest::load(&model)?;
    let names = features.unwrap_or_else(stages::learn_input::default_features);
    predict::check_feature_names(&model, &forest, &names)?;
    let bytes = forest.to_onnx(&names, env!("CARGO_PKG_VERSION"))?;
    let tmp = out.with_extension("onnx.tmp");
    std::fs::write(&tmp, &bytes)
        .and_then(|()| std::fs::rename(&tmp, &out))
        .with_context(|| format!("cannot write {}", out.display()))?;
    println!(
        "wrote {} ({} bytes): ONNX-ML TreeEnsembleClassifier, input `features` float32 [N, {}] \
         ({}), outputs `label` int64 [N] and `probabilities` float32 [N, {}]",
        out.display(),
        bytes.len(),
        forest.n_features(),
        names.join(", "),
        forest.n_classes()
    );
    Ok(EXIT_OK)
}

fn cmd_cluster(node: ClusterNode) -> Result<i32> {
    use crate::runner::cluster::serve;
    crate::runner::cluster::available().map_err(UsageError)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    match node {
        ClusterNode::Scheduler {
            bind,
            executor_timeout,
        } => rt.block_on(async {
            let o = serve::SchedulerOptions {
                bind,
                executor_timeout_s: executor_timeout,
            };
            let addr = serve::start_scheduler(&o).await.map_err(|e| anyhow!(e))?;
            println!(
                "reachflow scheduler listening on {addr}: reachflow run PIPELINE --cluster df://{addr}"
            );
            tokio::signal::ctrl_c()
                .await
                .context("cannot wait for Ctrl-C")?;
            Ok(EXIT_OK)
        }),
        ClusterNode::Executor {
            scheduler,
            bind,
            concurrency,
            memory_limit,
            work_dir,
            heartbeat,
        } => {
            let work_dir = work_dir.unwrap_or_else(|| {
                std::env::temp_dir().join(format!("reachflow-executor-{}", bind.port()))
            });
            let o = serve::ExecutorOptions {
                scheduler: scheduler.clone(),
                bind,
                concurrency,
                memory_limit,
                work_dir,
                heartbeat_s: heartbeat,
            };
            println!(
                "reachflow executor on {bind} for the scheduler at {scheduler} ({concurrency} \
                 tasks at once, scratch in {})",
                o.work_dir.display()
            );
            rt.block_on(serve::run_executor(&o)).map_err(|e| anyhow!(e))?;
            Ok(EXIT_OK)
        }
    }
}

fn cmd_run(
    pipeline: &Path,
    force: bool,
    progress: ProgressArg,
    cluster: Option<String>,
) -> Result<i32> {
    if let Some(c) = &cluster {
        crate::runner::cluster::available().map_err(UsageError)?;
        crate::runner::cluster::scheduler_url(c).map_err(UsageError)?;
    }
    let p = config::load(pipeline)?;
    let mode = match progress {
        ProgressArg::Auto => ProgressMode::Auto,
        ProgressArg::Lines => ProgressMode::Lines,
        ProgressArg::Quiet => ProgressMode::Quiet,
    };
    let summary = runner::run(
        &p,
        RunOptions {
            force,
            progress: mode,
            cluster,
        },
    )?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "run {} → {}", p.name, summary.run_dir.display())?;
    for o in &summary.outcomes {
        let rows: Vec<String> = o
            .rows
            .iter()
            .map(|(t, n)| format!("{t}: {n} rows"))
            .collect();
        let status = match (o.ran, o.sessions) {
            (true, Some(c)) if c.kept > 0 || c.removed > 0 => {
                let removed = match c.removed {
                    0 => String::new(),
                    r => format!(", {r} removed"),
                };
                format!(
                    "ran in {:.2} s ({} of {} sessions{removed})",
                    o.seconds,
                    c.processed,
                    c.processed + c.kept
                )
            }
            (true, _) => format!("ran in {:.2} s", o.seconds),
            (false, _) => "unchanged, skipped".to_string(),
        };
        writeln!(
            out,
            "  {:<18} {:<14} {:<20} {}",
            o.id,
            o.kind,
            status,
            rows.join(", ")
        )?;
    }
    for f in &summary.passes {
        let cpu = match f.cpu_ms_per_frame() {
            Some(ms) => format!(", {ms:.1} ms CPU a frame (all threads)"),
            None => String::new(),
        };
        writeln!(
            out,
            "frame pass ({}): {} frames in {:.1} s{cpu}",
            f.stages.join(" → "),
            f.frames,
            f.seconds
        )?;
    }
    // The tables are written and kept either way: a report that cannot be drawn is a warning.
    if let Some(r) = p.report.as_ref().filter(|r| r.enabled) {
        let written =
            crate::report::write(&summary.run_dir, r.title.as_deref()).map_err(|e| anyhow!(e));
        match written {
            Ok(w) => {
                writeln!(
                    out,
                    "report → {} ({} sections, {} files)",
                    w.index.display(),
                    w.sections.len(),
                    w.files.len() + 1
                )?;
                for m in &w.missing {
                    eprintln!("report: not in this run: {m}");
                }
            }
            Err(e) => eprintln!(
                "warning: the run finished but its report was not written: {}; after fixing \
                 it, run `reachflow report {}`",
                chain_message(&e),
                summary.run_dir.display()
            ),
        }
    }
    if summary.input_lost() {
        writeln!(
            out,
            "finished, but input was lost: {} bytes, {} chunks, {} messages, {} frames (see manifest.json)",
            summary.lost.bytes, summary.lost.chunks, summary.lost.messages, summary.lost.frames
        )?;
        return Ok(EXIT_INPUT_LOST);
    }
    Ok(EXIT_OK)
}

/// Bytes of a file, or of every file below a folder.
fn disk_bytes(p: &Path) -> u64 {
    match std::fs::metadata(p) {
        Ok(m) if m.is_dir() => std::fs::read_dir(p)
            .map(|rd| rd.flatten().map(|e| disk_bytes(&e.path())).sum())
            .unwrap_or(0),
        Ok(m) => m.len(),
        Err(_) => 0,
    }
}

fn cmd_import(spec: &crate::io::folders::FolderSpec, out: &Path) -> Result<i32> {
    if !(spec.frame_period_ms.is_finite() && spec.frame_period_ms > 0.0) {
        return Err(UsageError("--frame-period-ms must be a positive number".into()).into());
    }
    let task = runner::progress::Task::new(ProgressMode::Auto, "import", 0, "frames");
    let done = crate::io::folders::import(spec, out, &|k| task.inc(k)).map_err(|e| anyhow!(e))?;
    task.finish("imported");
    let mut o = std::io::stdout().lock();
    for (file, frames, unpaired) in &done {
        writeln!(
            o,
            "{}: {frames} frames{}",
            file.display(),
            if *unpaired > 0 {
                format!(", {unpaired} without a partner file (left out)")
            } else {
                String::new()
            }
        )?;
    }
    Ok(EXIT_OK)
}

fn cmd_simulate(
    sessions: u32,
    frames: u32,
    seed: u64,
    out: &Path,
    config: &str,
    layout: Layout,
) -> Result<i32> {
    if sessions == 0 || frames == 0 {
        return Err(
            UsageError("--sessions and --frames-per-session must be at least 1".into()).into(),
        );
    }
    let orchard = crate::sim::config::OrchardConfig::resolve(config)
        .map_err(|e| UsageError(format!("--config: {e}")))?;
    let total = u64::from(sessions) * u64::from(frames);
    let task = runner::progress::Task::new(ProgressMode::Auto, "simulate", total, "frames");
    let start = std::time::Instant::now();
    let counts = vec![frames; sessions as usize];
    let files = match layout {
        Layout::Mcap => crate::sim::record_sessions(out, &orchard, &counts, seed, &|k| task.inc(k)),
        Layout::Folders => {
            let mut base = crate::sim::SessionSpec::kinect("base", 0, seed);
            base.orchard = orchard.clone();
            crate::sim::write_folders(out, &base, &counts, seed, &|k| task.inc(k))
        }
    }
    .map_err(|e| anyhow!(e))?;
    let secs = start.elapsed().as_secs_f64();
    task.finish(&format!("{total} frames"));
    let bytes: u64 = files.iter().map(|f| disk_bytes(f)).sum();
    let mut o = std::io::stdout().lock();
    for f in &files {
        writeln!(o, "{}", f.display())?;
    }
    writeln!(
        o,
        "simulated and recorded {total} frames in {secs:.1} s: {:.1} frames/s, {:.1} MB on disk ({} threads)",
        total as f64 / secs.max(1e-9),
        bytes as f64 / 1e6,
        rayon::current_num_threads()
    )?;
    Ok(EXIT_OK)
}

fn cmd_validate(files: &[PathBuf]) -> Result<i32> {
    let mut code = EXIT_OK;
    for f in files {
        match config::load(f) {
            Ok(p) => {
                let problems = crate::runner::check_resources(&p);
                if !problems.is_empty() {
                    for e in problems {
                        eprintln!("error: {}: {e}", f.display());
                    }
                    code = EXIT_USAGE;
                    continue;
                }
                let tables = p.tables();
                println!(
                    "{}: ok ({} nodes, tables: {})",
                    f.display(),
                    p.nodes.len(),
                    tables.keys().cloned().collect::<Vec<_>>().join(", ")
                );
            }
            Err(ConfigError::Invalid(d)) => {
                eprint!("{d}");
                code = EXIT_USAGE;
            }
            Err(e) => {
                eprintln!("error: {e}");
                code = EXIT_USAGE;
            }
        }
    }
    Ok(code)
}

fn cmd_stages(kind: Option<&str>, json_schema: bool) -> Result<i32> {
    let mut out = std::io::stdout().lock();
    if json_schema {
        writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&config::pipeline_schema())?
        )?;
        return Ok(EXIT_OK);
    }
    let kinds = stages::kinds();
    if let Some(k) = kind
        && !kinds.iter().any(|d| d.name == k)
    {
        let names: Vec<&str> = kinds.iter().map(|d| d.name).collect();
        return Err(UsageError(format!(
            "unknown kind `{k}`; kinds are {}",
            config::diag::choices(&names)
        ))
        .into());
    }
    for d in kinds.iter().filter(|d| kind.is_none_or(|k| k == d.name)) {
        write!(out, "{}", crate::stages::describe(d))?;
    }
    Ok(EXIT_OK)
}

fn default_run_dir() -> Result<PathBuf> {
    let mut best: Option<(std::time::SystemTime, PathBuf)> = None;
    if let Ok(rd) = std::fs::read_dir("runs") {
        for e in rd.flatten() {
            let m = e.path().join(crate::store::manifest::FILE_NAME);
            if let Ok(t) = std::fs::metadata(&m).and_then(|md| md.modified())
                && best.as_ref().is_none_or(|(bt, _)| t > *bt)
            {
                best = Some((t, e.path()));
            }
        }
    }
    match best {
        Some((_, p)) => {
            eprintln!("using run {}", p.display());
            Ok(p)
        }
        None => Err(UsageError(
            "no run found under runs/; run a pipeline first (reachflow run pipelines/quickstart.yaml) or pass --run DIR".into(),
        )
        .into()),
    }
}

/// The formats of `reachflow export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ExportFormat {
    /// Apache Parquet (zstd).
    Parquet,
    /// Comma-separated values with a header.
    Csv,
    /// One JSON object per line.
    Ndjson,
}

impl ExportFormat {
    fn stored_as(self) -> &'static str {
        match self {
            ExportFormat::Parquet => "PARQUET",
            ExportFormat::Csv => "CSV",
            ExportFormat::Ndjson => "JSON",
        }
    }
    fn extension(self) -> &'static str {
        match self {
            ExportFormat::Parquet => "parquet",
            ExportFormat::Csv => "csv",
            ExportFormat::Ndjson => "ndjson",
        }
    }
}

fn run_dir_of(run: &Path) -> Result<PathBuf> {
    Ok(
        if run.extension().is_some_and(|e| e == "yaml" || e == "yml") {
            config::load(run)?.run_dir
        } else {
            run.to_path_buf()
        },
    )
}

/// A reader's snapshot of the run at `run_dir`: its last committed tables, whatever a run
/// writing meanwhile does.
fn take_snapshot(run_dir: &Path) -> Result<crate::store::snapshot::Snapshot> {
    use crate::store::snapshot::{Snapshot, SnapshotError};
    Snapshot::take(run_dir).map_err(|e| match e {
        SnapshotError::NotARun(_) => UsageError(format!(
            "{} has no manifest.json; is it a run directory? (run a pipeline first)",
            run_dir.display()
        ))
        .into(),
        e => e.into(),
    })
}

fn read_manifest(run_dir: &Path) -> Result<crate::store::manifest::Manifest> {
    crate::store::manifest::Manifest::read(run_dir)?.ok_or_else(|| {
        UsageError(format!(
            "{} has no manifest.json; is it a run directory? (run a pipeline first)",
            run_dir.display()
        ))
        .into()
    })
}

/// `reachflow export`: one table through DataFusion's `COPY … TO`.
fn cmd_export(
    run: &Path,
    table: &str,
    format: ExportFormat,
    partition_by: Option<&str>,
    out: &Path,
) -> Result<i32> {
    let run_dir = run_dir_of(run)?;
    let snapshot = take_snapshot(&run_dir)?;
    let manifest = snapshot.manifest();
    let tables = manifest.tables();
    let Some(rec) = tables.get(table) else {
        let names: Vec<&str> = tables.keys().copied().collect();
        return Err(UsageError(format!(
            "{} has no table `{table}`; its tables are {}",
            run_dir.display(),
            names.join(", ")
        ))
        .into());
    };
    if let Some(col) = partition_by
        && !rec.schema.iter().any(|c| c.name == col)
        && !(rec.by_session && col == "session")
    {
        let cols: Vec<&str> = rec.schema.iter().map(|c| c.name.as_str()).collect();
        return Err(UsageError(format!(
            "table `{table}` has no column `{col}` to partition by; its columns are {}",
            cols.join(", ")
        ))
        .into());
    }
    let folders: Vec<(String, PathBuf)> = tables
        .iter()
        .map(|(name, t)| (name.to_string(), run_dir.join(&t.path)))
        .collect();
    // Checked as written (before a folder is made inside a table), then as the system resolved
    // it (links, `..` after a folder that did not exist), before anything in it is replaced.
    let refuse_inside_a_table = |path: &Path| -> Result<()> {
        match crate::sql::table_folder_holding(path, &folders) {
            Some(holder) => Err(UsageError(format!(
                "--out {} is inside the folder of table `{holder}` of {}: the export would \
                 replace that table's files; export to a folder outside the run's tables",
                out.display(),
                run_dir.display()
            ))
            .into()),
            None => Ok(()),
        }
    };
    refuse_inside_a_table(out)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let dir = out
        .canonicalize()
        .with_context(|| format!("cannot resolve {}", out.display()))?;
    refuse_inside_a_table(&dir)?;
    let quoted = |p: &Path| p.display().to_string().replace('\'', "''");
    // What earlier exports of this table into this folder wrote goes first, whichever layout
    // they had: a plain file beside partition folders would be read as one data set.
    let mut marker = ExportMarker::read(&dir);
    for name in marker.0.remove(table).unwrap_or_default() {
        let p = dir.join(&name);
        // Only names directly in the folder (a marker is not trusted with paths).
        if name.contains(['/', '\\']) || name.starts_with('.') {
            continue;
        }
        let gone = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        if let Err(e) = gone
            && e.kind() != std::io::ErrorKind::NotFound
        {
            return Err(anyhow!("cannot replace {}: {e}", p.display()));
        }
    }
    let target = match partition_by {
        // A folder: DataFusion names the files inside each partition, so an earlier export's
        // partition folders are removed first (else both sets of files would be read).
        Some(col) => {
            let prefix = format!("{col}=");
            for e in std::fs::read_dir(&dir)
                .with_context(|| format!("cannot list {}", dir.display()))?
                .flatten()
            {
                if e.file_name().to_string_lossy().starts_with(&prefix) && e.path().is_dir() {
                    std::fs::remove_dir_all(e.path())
                        .with_context(|| format!("cannot replace {}", e.path().display()))?;
                }
            }
            format!("{}/", quoted(&dir))
        }
        None => {
            let file = dir.join(format!("{table}.{}", format.extension()));
            let _ = std::fs::remove_file(&file);
            quoted(&file)
        }
    };
    let mut sql = format!(
        "COPY (SELECT * FROM \"{}\") TO '{target}' STORED AS {}",
        table.replace('"', "\"\""),
        format.stored_as()
    );
    if let Some(col) = partition_by {
        // DataFusion takes the column bare here; it was checked against the table's columns.
        sql.push_str(&format!(" PARTITIONED BY ({col})"));
    }
    if format == ExportFormat::Csv {
        sql.push_str(" OPTIONS ('format.has_header' 'true')");
    }
    let rt = crate::sql::runtime()?;
    let (_, batches) = rt.block_on(async {
        let ctx = crate::sql::open_run(snapshot.root(), manifest).await?;
        crate::sql::collect(&ctx, &sql).await
    })?;
    let rows: u64 = batches
        .first()
        .and_then(|b| {
            b.column(0)
                .as_any()
                .downcast_ref::<datafusion::arrow::array::UInt64Array>()
                .map(|a| a.value(0))
        })
        .unwrap_or(0);
    let wrote: Vec<String> = match partition_by {
        Some(col) => std::fs::read_dir(&dir)
            .with_context(|| format!("cannot list {}", dir.display()))?
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&format!("{col}=")))
            .collect(),
        None => vec![format!("{table}.{}", format.extension())],
    };
    marker.0.insert(table.to_string(), wrote);
    marker.write(&dir)?;
    eprintln!(
        "wrote {rows} rows of `{table}` to {} ({}{})",
        dir.display(),
        format.extension(),
        partition_by
            .map(|c| format!(", partitioned by {c}"))
            .unwrap_or_default()
    );
    Ok(EXIT_OK)
}

/// What `reachflow export` wrote into a folder, per table (`.reachflow-export.json`), so the
/// next export of a table replaces exactly that.
#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
struct ExportMarker(std::collections::BTreeMap<String, Vec<String>>);

impl ExportMarker {
    const FILE: &'static str = ".reachflow-export.json";

    /// The folder's marker; none (or an unreadable one) is empty.
    fn read(dir: &Path) -> Self {
        std::fs::read_to_string(dir.join(Self::FILE))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default()
    }

    fn write(&self, dir: &Path) -> Result<()> {
        let path = dir.join(Self::FILE);
        std::fs::write(&path, serde_json::to_string_pretty(self)?)
            .with_context(|| format!("cannot write {}", path.display()))
    }
}

/// A duration in seconds (`--timeout`): a positive number, fractions allowed.
fn parse_seconds(text: &str) -> std::result::Result<std::time::Duration, String> {
    match text.trim().parse::<f64>() {
        Ok(s) if s.is_finite() && s > 0.0 && s < 1e9 => Ok(std::time::Duration::from_secs_f64(s)),
        _ => Err(format!(
            "`{text}` is not a number of seconds above 0, e.g. 30 or 0.5"
        )),
    }
}

/// A byte count (`--memory-limit`): a whole number, with an optional unit: K/KB = 1000,
/// KiB = 1024, likewise M, G and T (`4GiB`, `500MB`, `1073741824`).
fn parse_bytes(text: &str) -> std::result::Result<u64, String> {
    let bad = || {
        format!(
            "`{text}` is not a byte count: give a whole number with an optional unit, e.g. 4GiB, 500MB or 1073741824"
        )
    };
    let t = text.trim();
    let split = t.find(|c: char| !c.is_ascii_digit()).unwrap_or(t.len());
    let (digits, unit) = t.split_at(split);
    let n: u64 = digits.parse().map_err(|_| bad())?;
    let scale: u64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1,
        "k" | "kb" => 1_000,
        "kib" => 1 << 10,
        "m" | "mb" => 1_000_000,
        "mib" => 1 << 20,
        "g" | "gb" => 1_000_000_000,
        "gib" => 1 << 30,
        "t" | "tb" => 1_000_000_000_000,
        "tib" => 1 << 40,
        _ => return Err(bad()),
    };
    match n.checked_mul(scale) {
        Some(b) if b > 0 => Ok(b),
        _ => Err(bad()),
    }
}

fn cmd_sql(
    cluster: Option<&str>,
    limits: crate::sql::Limits,
    run: Option<&Path>,
    file: Option<&Path>,
    query: Option<&str>,
    format: Format,
    out: Option<&Path>,
) -> Result<i32> {
    if cluster.is_some() {
        crate::runner::cluster::available().map_err(UsageError)?;
    }
    let run_dir = match run {
        Some(p) => run_dir_of(p)?,
        None => default_run_dir()?,
    };
    let sql = match (file, query) {
        (Some(f), _) => std::fs::read_to_string(f)
            .with_context(|| format!("cannot read query file {}", f.display()))?,
        (None, Some(q)) => q.to_string(),
        (None, None) => return Err(UsageError("give a query or -f FILE".into()).into()),
    };
    let snapshot = take_snapshot(&run_dir)?;
    let rt = crate::sql::runtime()?;
    let result = rt.block_on(async {
        let ctx = match cluster {
            None => crate::sql::context(&limits)?,
            Some(address) => crate::runner::cluster::remote_context(address)
                .await
                .map_err(crate::sql::SqlError::Run)?,
        };
        let ctx = crate::sql::open_run_in(ctx, snapshot.root(), snapshot.manifest()).await?;
        crate::sql::protect_run(&ctx, &run_dir, snapshot.manifest());
        crate::sql::collect_within(&ctx, &sql, &limits).await
    });
    let (schema, batches) = match result {
        Ok(r) => r,
        Err(e) => {
            // A cancelled query's operator may still be inside one computation: do not wait.
            rt.shutdown_background();
            return Err(e.into());
        }
    };
    let bytes = crate::sql::render(&schema, &batches, format)?;
    match out {
        Some(path) => {
            std::fs::write(path, &bytes)
                .with_context(|| format!("cannot write {}", path.display()))?;
            let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
            eprintln!("wrote {rows} rows to {}", path.display());
        }
        None => {
            let mut o = std::io::stdout().lock();
            o.write_all(&bytes)?;
            o.flush()?;
        }
    }
    Ok(EXIT_OK)
}
