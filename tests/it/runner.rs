//! The runner: tables on disk, the manifest, caching and re-runs.

use crate::common::{cli, pipeline, small_spec, sql_csv, tmp, write_bag};

const STAGES: &str = "stages:
  - id: quality
    kind: frame_quality
    inputs: [frames]
    min_depth_m: 0.5
  - id: per_session
    kind: sql
    inputs: [frames, quality]
    query: SELECT f.session, count(*) AS n, avg(q.depth_valid_frac) AS valid FROM frames f JOIN quality q USING (session, frame) GROUP BY f.session
";

fn statuses(stdout: &str) -> Vec<(String, bool)> {
    // The node lines: indented, after the `run … → …` line (the frame passes' figures and the
    // report follow them, unindented).
    stdout
        .lines()
        .skip(1)
        .filter(|l| l.starts_with("  "))
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            let id = w.next()?.to_string();
            Some((id, l.contains(" ran in ")))
        })
        .collect()
}

#[test]
fn tables_land_as_hive_partitioned_parquet_with_a_manifest() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    write_bag(&bags, &small_spec("alpha", 6));
    write_bag(&bags, &small_spec("beta", 4));
    let p = pipeline(dir.path(), "", STAGES);
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "lines"],
    );
    assert_eq!(out.code, 0, "{out:?}");
    assert!(
        out.stderr.contains("[quality]"),
        "progress lines on stderr: {}",
        out.stderr
    );
    let run = dir.path().join("run");
    for t in [
        "frames",
        "frames_sessions",
        "frames_unpaired",
        "quality",
        "per_session",
    ] {
        assert!(run.join(t).is_dir(), "table {t}");
    }
    assert!(
        run.join("frames/session=alpha/part-00000.parquet")
            .is_file()
    );
    assert!(run.join("frames/session=beta/part-00000.parquet").is_file());
    assert!(
        run.join("quality/session=alpha/part-00000.parquet")
            .is_file()
    );
    assert!(!run.join(".tmp").exists());

    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["pipeline"], "test");
    let frames = &m["stages"]["frames"];
    assert_eq!(frames["kind"], "mcap");
    assert_eq!(frames["tables"]["frames"]["rows"], 10);
    assert_eq!(frames["tables"]["frames_sessions"]["rows"], 2);
    assert_eq!(frames["tables"]["frames"]["by_session"], true);
    let inputs = frames["input_hashes"].as_object().unwrap();
    assert_eq!(inputs.len(), 2);
    assert!(inputs.keys().all(|k| k.starts_with("file:")));
    assert_eq!(frames["config_hash"].as_str().unwrap().len(), 64);
    // The build that made the tables, as `reachflow --version` names it.
    let version = cli(dir.path(), &["--version"]);
    let build = frames["build"].as_str().unwrap();
    assert_eq!(build.len(), 16);
    assert!(
        version.stdout.contains(&format!("(build {build})")),
        "{version:?}"
    );
    let cols: Vec<&str> = frames["tables"]["frames"]["schema"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(cols.first(), Some(&"frame"));
    assert_eq!(cols.last(), Some(&"session"));
    assert_eq!(
        m["stages"]["quality"]["input_hashes"]["frames"],
        frames["key"]
    );
    assert_eq!(m["stages"]["quality"]["tables"]["quality"]["rows"], 10);

    let csv = sql_csv(
        &run,
        "SELECT session, n, valid > 0.5 AND valid < 1.0 AS plausible FROM per_session ORDER BY session",
    );
    assert_eq!(csv, "session,n,plausible\nalpha,6,true\nbeta,4,true\n");
}

#[test]
fn unchanged_stages_are_skipped_and_changes_rerun_what_depends_on_them() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    write_bag(&bags, &small_spec("one", 5));
    let p = pipeline(dir.path(), "", STAGES);
    let run = |args: &[&str]| {
        let mut a = vec!["run", p.to_str().unwrap(), "--progress", "quiet"];
        a.extend_from_slice(args);
        let o = cli(dir.path(), &a);
        assert_eq!(o.code, 0, "{o:?}");
        statuses(&o.stdout)
    };
    let all = |v: &[(String, bool)], ran: bool| v.iter().all(|(_, r)| *r == ran);
    assert!(all(&run(&[]), true));
    let second = run(&[]);
    assert_eq!(second.len(), 3);
    assert!(all(&second, false), "second run skips: {second:?}");

    // A changed stage config re-runs it and what reads it, not its source.
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("min_depth_m: 0.5", "min_depth_m: 0.8");
    std::fs::write(&p, text).unwrap();
    let third = run(&[]);
    assert_eq!(
        third,
        vec![
            ("frames".into(), false),
            ("quality".into(), true),
            ("per_session".into(), true)
        ]
    );

    // --force re-runs everything.
    assert!(all(&run(&["--force"]), true));

    // New input data re-runs the source and everything after it.
    write_bag(&bags, &small_spec("two", 3));
    let fifth = run(&[]);
    assert!(all(&fifth, true), "{fifth:?}");
    let csv = sql_csv(&dir.path().join("run"), "SELECT count(*) AS n FROM frames");
    assert_eq!(csv, "n\n8\n");

    // A deleted table is rebuilt even when the key matches.
    std::fs::remove_dir_all(dir.path().join("run/quality")).unwrap();
    let sixth = run(&[]);
    assert_eq!(sixth[1], ("quality".into(), true));
}

#[test]
fn a_missing_input_folder_names_the_pattern() {
    let dir = tmp();
    let p = pipeline(dir.path(), "", "");
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 1);
    assert!(
        out.stderr.contains("no file matches") && out.stderr.contains("bags/*.mcap"),
        "{}",
        out.stderr
    );
}

#[test]
fn generate_records_the_built_in_sessions_once_and_reuses_them() {
    let dir = tmp();
    let data = dir.path().join("bags");
    let extra = format!(
        "    generate:\n      sessions: 2\n      frames_per_session: 3\n      seed: 5\n      out_dir: \"{}\"\n",
        data.display()
    );
    let p = pipeline(dir.path(), &extra, "");
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 0, "{out:?}");
    let files: Vec<_> = std::fs::read_dir(&data)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .filter(|n| n.to_string_lossy().ends_with(".mcap"))
        .collect();
    assert_eq!(files.len(), 2, "{files:?}");
    assert!(
        data.join(".reachflow-generated.json").is_file(),
        "completion marker"
    );
    let first = std::fs::read(data.join("session-00.mcap")).unwrap();
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 0);
    assert!(out.stdout.contains("skipped"));
    assert_eq!(
        std::fs::read(data.join("session-00.mcap")).unwrap(),
        first,
        "not re-recorded"
    );
    let csv = sql_csv(
        &dir.path().join("run"),
        "SELECT session, rgb_width, rgb_height, depth_width, depth_height, count(*) AS n FROM frames GROUP BY 1,2,3,4,5 ORDER BY 1",
    );
    assert_eq!(
        csv,
        "session,rgb_width,rgb_height,depth_width,depth_height,n\nsession-00,1920,1080,512,424,3\nsession-01,1920,1080,512,424,3\n"
    );
}

#[test]
fn recording_is_byte_identical_for_a_seed() {
    let dir = tmp();
    let a = write_bag(dir.path(), &small_spec("same", 4));
    let first = std::fs::read(&a).unwrap();
    let b = write_bag(dir.path(), &small_spec("same", 4));
    assert_eq!(std::fs::read(b).unwrap(), first);
}

#[test]
fn an_interrupted_or_reconfigured_recording_is_recorded_again() {
    let dir = tmp();
    let data = dir.path().join("bags");
    let generate = |sessions: u32, seed: u64| {
        format!(
            "    generate:\n      sessions: {sessions}\n      frames_per_session: 2\n      seed: {seed}\n      out_dir: \"{}\"\n",
            data.display()
        )
    };
    let p = pipeline(dir.path(), &generate(2, 1), "");
    let run = || {
        cli(
            dir.path(),
            &["run", p.to_str().unwrap(), "--progress", "quiet"],
        )
    };
    assert_eq!(run().code, 0);
    let first = std::fs::read(data.join("session-00.mcap")).unwrap();
    // Interrupted: the marker and one session are missing.
    std::fs::remove_file(data.join(".reachflow-generated.json")).unwrap();
    std::fs::remove_file(data.join("session-01.mcap")).unwrap();
    let o = run();
    assert_eq!(o.code, 0, "{o:?}");
    assert!(o.stderr.contains("recording it again"), "{}", o.stderr);
    assert!(data.join("session-01.mcap").is_file());
    assert_eq!(std::fs::read(data.join("session-00.mcap")).unwrap(), first);
    // A smaller set with another seed replaces the old one entirely.
    let p2 = pipeline(dir.path(), &generate(1, 2), "");
    let o = cli(
        dir.path(),
        &["run", p2.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{o:?}");
    assert!(
        !data.join("session-01.mcap").exists(),
        "stale session removed"
    );
    assert_ne!(std::fs::read(data.join("session-00.mcap")).unwrap(), first);
    let csv = sql_csv(&dir.path().join("run"), "SELECT count(*) AS n FROM frames");
    assert_eq!(csv, "n\n2\n");
}

#[test]
fn a_run_never_takes_over_a_folder_that_is_not_a_run() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    let bag = write_bag(&bags, &small_spec("one", 3));
    // `run_dir: .`: the working folder holds the recordings (and a folder named like a table).
    std::fs::create_dir_all(dir.path().join("frames")).unwrap();
    std::fs::write(dir.path().join("frames/notes.txt"), "mine").unwrap();
    let p = dir.path().join("here.yaml");
    std::fs::write(
        &p,
        "name: here\nrun_dir: .\nsources:\n  - id: frames\n    kind: mcap\n    paths: [\"bags/*.mcap\"]\n",
    )
    .unwrap();
    let o = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 1, "{o:?}");
    assert!(o.stderr.contains("not a reachflow run"), "{}", o.stderr);
    assert!(bag.is_file());
    assert_eq!(
        std::fs::read_to_string(dir.path().join("frames/notes.txt")).unwrap(),
        "mine"
    );
    assert!(!dir.path().join("manifest.json").exists());
    // Nor one whose manifest.json is someone else's.
    std::fs::write(dir.path().join("manifest.json"), "{\"name\": \"webapp\"}").unwrap();
    let o = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 1, "{o:?}");
    assert!(
        o.stderr.contains("not a reachflow manifest"),
        "{}",
        o.stderr
    );
    assert!(bag.is_file());
    assert_eq!(
        std::fs::read_to_string(dir.path().join("manifest.json")).unwrap(),
        "{\"name\": \"webapp\"}"
    );

    // An empty folder made beforehand becomes a run, and stays one on the next run.
    std::fs::create_dir_all(dir.path().join("made")).unwrap();
    let p = pipeline(dir.path(), "", "");
    let text = std::fs::read_to_string(&p).unwrap().replace(
        &format!("run_dir: {}", dir.path().join("run").display()),
        &format!("run_dir: {}", dir.path().join("made").display()),
    );
    std::fs::write(&p, text).unwrap();
    for _ in 0..2 {
        let o = cli(
            dir.path(),
            &["run", p.to_str().unwrap(), "--progress", "quiet"],
        );
        assert_eq!(o.code, 0, "{o:?}");
    }
    assert!(dir.path().join("made/manifest.json").is_file());

    // An empty `run_dir` is a validation error at its place.
    std::fs::write(
        &p,
        "name: empty\nrun_dir: \"\"\nsources:\n  - id: frames\n    kind: mcap\n    paths: [\"bags/*.mcap\"]\n",
    )
    .unwrap();
    let o = cli(dir.path(), &["validate", p.to_str().unwrap()]);
    assert_eq!(o.code, 2, "{o:?}");
    assert!(
        o.stderr.contains(":2:10: run_dir: an empty path"),
        "{}",
        o.stderr
    );
}

#[test]
fn a_table_damaged_on_disk_is_reported_by_sql_and_made_again_by_the_next_run() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    write_bag(&bags, &small_spec("one", 4));
    let p = pipeline(dir.path(), "", STAGES);
    let run = || {
        cli(
            dir.path(),
            &["run", p.to_str().unwrap(), "--progress", "quiet"],
        )
    };
    assert_eq!(run().code, 0);
    let part = dir
        .path()
        .join("run/quality/session=one/part-00000.parquet");
    assert!(part.is_file());
    // Emptied (as a full disk or a careless copy leaves it).
    std::fs::write(&part, b"").unwrap();
    let r = dir.path().join("run");
    let o = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            r.to_str().unwrap(),
            "SELECT count(*) FROM quality",
        ],
    );
    assert_ne!(o.code, 0, "{o:?}");
    assert!(
        o.stderr.contains("table `quality` is damaged") && o.stderr.contains("part-00000.parquet"),
        "{}",
        o.stderr
    );
    let o = run();
    assert_eq!(o.code, 0, "{o:?}");
    assert!(
        o.stderr.contains("session `one`")
            && o.stderr.contains("stage `quality` processes it again"),
        "{}",
        o.stderr
    );
    assert_eq!(statuses(&o.stdout)[1], ("quality".into(), true));
    assert_eq!(sql_csv(&r, "SELECT count(*) AS n FROM quality"), "n\n4\n");
}

/// A second run on a run directory that another run is writing stops at once with exit code 2,
/// naming the directory and the other run; once that run is over, the directory is usable.
#[test]
fn a_second_writer_of_a_run_directory_is_refused() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    write_bag(&bags, &small_spec("one", 3));
    let p = pipeline(dir.path(), "", STAGES);
    let args = ["run", p.to_str().unwrap(), "--progress", "quiet"];
    let first = cli(dir.path(), &args);
    assert_eq!(first.code, 0, "{first:?}");
    let lock_path = dir.path().join("run").join(".reachflow.lock");
    let text = std::fs::read_to_string(&lock_path).expect("the run leaves its lock file");
    assert!(text.starts_with("pid "), "{text}");

    // This test process stands in for a run in progress: it holds the OS lock.
    let held = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&lock_path)
        .unwrap();
    held.lock().expect("lock the run directory");
    std::fs::write(&lock_path, "pid 4242 since_unix_s 1798052645\n").unwrap();
    let second = cli(dir.path(), &args);
    assert_eq!(second.code, 2, "{second:?}");
    assert!(
        second
            .stderr
            .contains("is being written by another reachflow run (pid 4242, since 2026-12-23"),
        "{}",
        second.stderr
    );
    assert!(second.stderr.contains("run"), "{}", second.stderr);
    held.unlock().unwrap();
    drop(held);
    let third = cli(dir.path(), &args);
    assert_eq!(third.code, 0, "{third:?}");
}

/// The line of stage `id` in a run's summary.
fn status_of<'a>(stdout: &'a str, id: &str) -> &'a str {
    stdout
        .lines()
        .find(|l| l.split_whitespace().next() == Some(id))
        .unwrap_or("")
}

/// Sessions alpha (6 frames) and beta (4) in `dir/bags`, STAGES over them, and the recording of
/// beta.
fn alpha_and_beta(dir: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let bags = dir.join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    write_bag(&bags, &small_spec("alpha", 6));
    let beta = write_bag(&bags, &small_spec("beta", 4));
    (pipeline(dir, "", STAGES), beta)
}

/// Run `p` in `dir`, expect success, return stdout.
fn run_ok(dir: &std::path::Path, p: &std::path::Path) -> String {
    let o = cli(dir, &["run", p.to_str().unwrap(), "--progress", "quiet"]);
    assert_eq!(o.code, 0, "{o:?}");
    o.stdout
}

#[test]
fn adding_a_session_processes_only_that_session_and_a_gone_one_loses_its_partitions() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    let (p, beta) = alpha_and_beta(dir.path());
    let run = || run_ok(dir.path(), &p);
    run();
    let runs = dir.path().join("run");
    let alpha_part = runs.join("quality/session=alpha/part-00000.parquet");
    let alpha_bytes = std::fs::read(&alpha_part).unwrap();
    let alpha_modified = std::fs::metadata(&alpha_part).unwrap().modified().unwrap();

    // A third session: only it goes through the frame stages; the table stage reads all three.
    write_bag(&bags, &small_spec("gamma", 5));
    let out = run();
    let quality = status_of(&out, "quality");
    assert!(quality.contains("(1 of 3 sessions)"), "{out}");
    assert!(status_of(&out, "per_session").contains("ran in"), "{out}");
    assert_eq!(std::fs::read(&alpha_part).unwrap(), alpha_bytes);
    assert_eq!(
        std::fs::metadata(&alpha_part).unwrap().modified().unwrap(),
        alpha_modified,
        "alpha's partition is kept, not rewritten"
    );
    let csv = sql_csv(&runs, "SELECT session, n FROM per_session ORDER BY session");
    assert_eq!(csv, "session,n\nalpha,6\nbeta,4\ngamma,5\n");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(runs.join("manifest.json")).unwrap())
            .unwrap();
    let q = &m["stages"]["quality"];
    assert_eq!(q["tables"]["quality"]["rows"], 15);
    assert_eq!(q["sessions"]["gamma"]["rows"]["quality"], 5);
    assert_eq!(
        m["stages"]["frames"]["sessions"]["gamma"]["key"]
            .as_str()
            .unwrap()
            .len(),
        64
    );

    // A recording removed: its partitions go, nothing else is processed.
    std::fs::remove_file(&beta).unwrap();
    let out = run();
    assert!(
        status_of(&out, "quality").contains("(0 of 2 sessions, 1 removed)"),
        "{out}"
    );
    assert!(!runs.join("quality/session=beta").exists());
    let csv = sql_csv(&runs, "SELECT count(*) AS n FROM quality");
    assert_eq!(csv, "n\n11\n");

    // Nothing changed: nothing runs.
    let out = run();
    assert!(statuses(&out).iter().all(|(_, ran)| !ran), "{out}");
}

#[test]
fn a_run_cut_short_resumes_at_the_first_session_it_did_not_record() {
    let dir = tmp();
    let (p, _) = alpha_and_beta(dir.path());
    let run = || run_ok(dir.path(), &p);
    run();
    // As a run killed after recording alpha leaves it: beta's partition not moved in, and not
    // in the manifest (which is saved after every session).
    let runs = dir.path().join("run");
    let path = runs.join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let q = m["stages"]["quality"].as_object_mut().unwrap();
    q["sessions"].as_object_mut().unwrap().remove("beta");
    q.insert("key".into(), "".into());
    std::fs::write(&path, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    std::fs::remove_dir_all(runs.join("quality/session=beta")).unwrap();

    let out = run();
    assert!(
        status_of(&out, "quality").contains("(1 of 2 sessions)"),
        "{out}"
    );
    let csv = sql_csv(
        &runs,
        "SELECT session, count(*) AS n FROM quality GROUP BY session ORDER BY session",
    );
    assert_eq!(csv, "session,n\nalpha,6\nbeta,4\n");
}

#[test]
fn growing_a_generated_set_records_only_the_new_sessions() {
    let dir = tmp();
    let data = dir.path().join("bags");
    let generate = |sessions: u32| {
        format!(
            "    generate:\n      sessions: {sessions}\n      frames_per_session: 2\n      seed: 3\n      out_dir: \"{}\"\n",
            data.display()
        )
    };
    let run = |sessions: u32| {
        run_ok(
            dir.path(),
            &pipeline(dir.path(), &generate(sessions), STAGES),
        )
    };
    run(2);
    let first = data.join("session-00.mcap");
    let modified = std::fs::metadata(&first).unwrap().modified().unwrap();
    let out = run(3);
    assert!(data.join("session-02.mcap").is_file());
    assert_eq!(
        std::fs::metadata(&first).unwrap().modified().unwrap(),
        modified,
        "session-00 is not recorded again"
    );
    assert!(
        status_of(&out, "quality").contains("(1 of 3 sessions)"),
        "{out}"
    );
}

#[test]
fn a_stage_error_names_the_session_and_its_recording() {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    // The orchard scene (two Kinect-size frames): the detector finds apples, so the depth stage
    // needs the depth camera's calibration, which the source is told to read from a topic the
    // bag lacks.
    let spec = reachflow::sim::SessionSpec::kinect("north", 2, 11);
    let bag = write_bag(&bags, &spec);
    let p = pipeline(
        dir.path(),
        "    topics: {depth_info: [/nope/camera_info]}\n",
        "stages:\n  - {id: detections, kind: detect, inputs: [frames]}\n  - {id: candidates, kind: depth, inputs: [detections], mapping: registered}\n",
    );
    let o = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 1, "{o:?}");
    assert!(
        o.stderr.contains("stage `candidates`")
            && o.stderr.contains("session `north`")
            && o.stderr.contains(&bag.display().to_string()),
        "{}",
        o.stderr
    );
}

/// A binary built without the `cluster` feature refuses `--cluster` and `reachflow cluster` with
/// the command that builds one that has it, before reading any data.
#[cfg(not(feature = "cluster"))]
#[test]
fn without_the_cluster_feature_cluster_commands_say_how_to_build_it() {
    let dir = tmp();
    let p = pipeline(dir.path(), "", "stages: []\n");
    for args in [
        vec![
            "run",
            p.to_str().unwrap(),
            "--cluster",
            "df://127.0.0.1:50050",
        ],
        vec!["cluster", "scheduler"],
        vec!["sql", "--cluster", "df://127.0.0.1:50050", "SELECT 1"],
    ] {
        let o = cli(dir.path(), &args);
        assert_eq!(o.code, 2, "{args:?}: {o:?}");
        assert!(
            o.stderr.contains("--features cluster"),
            "{args:?}: {}",
            o.stderr
        );
    }
}
