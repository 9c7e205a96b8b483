//! A Ballista cluster of reachflow processes on 127.0.0.1 (free ports): a scheduler and two
//! executors run quickstart's frame stages; every table equals a local run's, also when an
//! executor is killed in the middle of the pass.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{cli, tmp};

/// A child process killed when the test ends, however it ends.
struct Node(Child);

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> Option<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").ok()?;
    Some(l.local_addr().ok()?.port())
}

fn spawn(cwd: &Path, args: &[&str], log: &Path) -> Node {
    let err = std::fs::File::create(log).expect("log file");
    Node(
        Command::new(env!("CARGO_BIN_EXE_reachflow"))
            .args(args)
            .current_dir(cwd)
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .expect("start reachflow"),
    )
}

fn listening(port: u16, within: Duration) -> bool {
    let start = Instant::now();
    while start.elapsed() < within {
        if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    false
}

/// quickstart.yaml's sources, frame stages and its `sql` table stage, with a small generated set,
/// `run_dir` and one small `active_learning` experiment (whose loops run on the cluster).
fn quickstart_small(dir: &Path, run: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/quickstart.yaml"),
    )
    .expect("quickstart.yaml");
    let drop = [
        "envelope",
        "al",
        "filter_eval",
        "al_corridor",
        "filter_eval_corridor",
    ];
    let mut out = String::new();
    let mut skipping = false;
    for line in text.lines() {
        if let Some(id) = line.strip_prefix("  - id: ") {
            skipping = drop.contains(&id.trim());
        } else if !line.starts_with(' ') {
            skipping = line.starts_with("report:") || line.starts_with("experiments:");
        }
        if !skipping {
            out.push_str(line);
            out.push('\n');
        }
    }
    let out = out
        .replace("runs/quickstart", &dir.join(run).display().to_string())
        .replace("data/quickstart", &dir.join("data").display().to_string())
        .replace("sessions: 2", "sessions: 4")
        .replace("frames_per_session: 60", "frames_per_session: 8")
        + "experiments:
  - id: al
    kind: active_learning
    inputs: [features, labels]
    repetitions: 2
    labelled: 60
    test_fraction: 0.25
    heldout: 20
    trees: 10
    committee: {members: 3, trees: 5}
    protocol_a: {initial_sizes: [4, 8], budgets: [5, 10], heldout_every: 5}
    protocol_b: {pool: null, batch: 5, rounds: 2}
  - id: filter_eval
    kind: filter_eval
    inputs: [features, labels]
    repetitions: 2
    labelled: 60
    test_fraction: 0.25
    heldout: 20
    trees: 10
    initial: 4
    queries: 10
    cost_sample: 10
";
    let file = dir.join(format!("{run}.yaml"));
    std::fs::write(&file, out).expect("pipeline file");
    file
}

/// Whether column `c` holds measured durations, different in every run (the columns
/// `benches/compare_runs.py` leaves out).
fn timing(c: &str) -> bool {
    [
        "oracle_ns",
        "fit_ms",
        "score_ms",
        "fit_ms_mean",
        "score_ms_mean",
    ]
    .contains(&c)
        || c.contains("_us_")
        || c.contains("ms_saved")
        || c.starts_with("ik_ms_per_frame")
}

/// Every table of a run as CSV sorted row by row, timing columns left out and the run's own
/// folder written as `RUN`.
fn tables(dir: &Path, run: &str) -> Vec<(String, String)> {
    let run_dir = dir.join(run);
    let m: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run_dir.join("manifest.json")).expect("manifest"),
    )
    .expect("manifest json");
    let mut out = Vec::new();
    for stage in m["stages"].as_object().expect("stages").values() {
        for (name, t) in stage["tables"].as_object().expect("tables") {
            let cols: Vec<String> = t["schema"]
                .as_array()
                .expect("schema")
                .iter()
                .filter_map(|c| c["name"].as_str())
                .filter(|c| !timing(c))
                .map(|c| format!("\"{c}\""))
                .collect();
            let order: Vec<String> = (1..=cols.len()).map(|i| i.to_string()).collect();
            let q = format!(
                "SELECT {} FROM {name} ORDER BY {}",
                cols.join(", "),
                order.join(", ")
            );
            let o = cli(
                dir,
                &[
                    "sql",
                    "--run",
                    run_dir.to_str().unwrap(),
                    "--format",
                    "csv",
                    &q,
                ],
            );
            assert_eq!(o.code, 0, "{name}: {o:?}");
            let csv = o.stdout.replace(&run_dir.display().to_string(), "RUN");
            out.push((name.clone(), csv));
        }
    }
    out.sort();
    out
}

#[test]
fn quickstart_on_a_two_executor_cluster_equals_a_local_run_even_when_an_executor_dies() {
    let Some([sched, e1, e2]) = (0..3)
        .map(|_| free_port())
        .collect::<Option<Vec<u16>>>()
        .and_then(|v| <[u16; 3]>::try_from(v).ok())
    else {
        eprintln!("skipped: cannot bind a port on 127.0.0.1");
        return;
    };
    let dir = tmp();
    let d = dir.path();
    // Every process works in the repository (the pipeline's default arm, data/arms/, is
    // relative to it); the pipelines, recordings and runs are in the temp folder.
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let sched_addr = format!("127.0.0.1:{sched}");
    let _scheduler = spawn(
        repo,
        &[
            "cluster",
            "scheduler",
            "--bind",
            &sched_addr,
            "--executor-timeout",
            "15",
        ],
        &d.join("scheduler.log"),
    );
    assert!(
        listening(sched, Duration::from_secs(30)),
        "the scheduler did not listen: {}",
        std::fs::read_to_string(d.join("scheduler.log")).unwrap_or_default()
    );
    let executor = |port: u16, name: &str| {
        let bind = format!("127.0.0.1:{port}");
        let work = d.join(format!("{name}-work"));
        let args = [
            "cluster",
            "executor",
            "--scheduler",
            &sched_addr,
            "--bind",
            &bind,
            "--heartbeat",
            "1",
            "--work-dir",
            work.to_str().unwrap(),
        ];
        spawn(repo, &args, &d.join(format!("{name}.log")))
    };
    let mut first = executor(e1, "executor-1");
    let _second = executor(e2, "executor-2");
    assert!(
        listening(e1, Duration::from_secs(30)),
        "executor 1 did not listen"
    );
    assert!(
        listening(e2, Duration::from_secs(30)),
        "executor 2 did not listen"
    );

    let local = quickstart_small(d, "local");
    let o = cli(
        repo,
        &["run", local.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{o:?}");
    let want = tables(d, "local");
    assert!(want.len() >= 15, "{want:?}");

    let cluster_url = format!("df://{sched_addr}");
    let on_cluster = quickstart_small(d, "cluster");
    let args = [
        "run",
        on_cluster.to_str().unwrap(),
        "--progress",
        "lines",
        "--cluster",
        &cluster_url,
    ];
    let o = cli(repo, &args);
    assert_eq!(o.code, 0, "{o:?}");
    assert!(o.stderr.contains("on the cluster"), "{}", o.stderr);
    assert!(
        o.stderr.contains("its loops on the cluster"),
        "the experiment's loops ran on the cluster: {}",
        o.stderr
    );
    assert!(
        o.stderr.contains("its repetitions on the cluster"),
        "filter_eval's repetitions ran on the cluster: {}",
        o.stderr
    );
    assert_eq!(
        tables(d, "cluster"),
        want,
        "the cluster's tables are the local run's"
    );
    let model = |run: &str| std::fs::read(d.join(run).join("_models/filter_eval.json")).ok();
    assert!(model("local").is_some(), "filter_eval saved its model");
    assert_eq!(
        model("cluster"),
        model("local"),
        "filter_eval's model from the cluster is the local run's, byte for byte"
    );

    // Again, every session, with executor 1 killed as soon as the pass has started: its task
    // runs again on executor 2 and nothing is written twice or lost.
    let mut args = args.to_vec();
    args.push("--force");
    let run = Command::new(env!("CARGO_BIN_EXE_reachflow"))
        .args(&args)
        .current_dir(repo)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the run");
    // Killed once it is writing a session (its temporary folders carry its pid).
    let started = Instant::now();
    let pid = format!("-{}-", first.0.id());
    let busy = || {
        std::fs::read_dir(d.join("cluster/.tmp")).is_ok_and(|entries| {
            entries
                .flatten()
                .any(|e| e.file_name().to_string_lossy().contains(&pid))
        })
    };
    while started.elapsed() < Duration::from_secs(60) && !busy() {
        std::thread::sleep(Duration::from_millis(10));
    }
    let was_busy = busy();
    let _ = first.0.kill();
    let _ = first.0.wait();
    let o = run.wait_with_output().expect("the run ends");
    assert!(
        o.status.success(),
        "the run with a killed executor failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(was_busy, "executor 1 was killed while writing a session");
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("on the cluster"),
        "the pass ran on the cluster"
    );
    assert_eq!(
        tables(d, "cluster"),
        want,
        "equal tables after an executor died"
    );
}
