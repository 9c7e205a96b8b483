//! `reachflow sql` over a run: formats, shipped queries, errors, and a snapshot of frames.

use crate::common::{cli, pipeline, small_spec, sql_csv, tmp, write_bag};

fn small_run() -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tmp();
    let bags = dir.path().join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    let mut a = small_spec("north", 4);
    a.drop_depth = vec![2];
    write_bag(&bags, &a);
    write_bag(&bags, &small_spec("south", 3));
    // The tables the shipped queries read (the pattern scene has no ground truth: 0 rows).
    let stages = format!(
        "stages:\n  - id: frame_quality\n    kind: frame_quality\n    inputs: [frames]\n  - id: gt_apples\n    kind: gt_apples\n    inputs: [frames]\n  - id: detections\n    kind: detect\n    inputs: [frames]\n  - id: candidates\n    kind: depth\n    inputs: [detections]\n  - id: points\n    kind: project\n    inputs: [candidates]\n  - id: perception_eval\n    kind: perception_eval\n    inputs: [points]\n  - id: labels\n    kind: label\n    inputs: [points]\n    urdf: {urdf}\n",
        urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/data/arms/orchard_pprrr.urdf")
    );
    let p = pipeline(dir.path(), "", &stages);
    let out = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(out.code, 0, "{out:?}");
    let run = dir.path().join("run");
    (dir, run)
}

#[test]
fn frames_table_snapshot() {
    let (dir, run) = small_run();
    let out = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            run.to_str().unwrap(),
            "SELECT session, frame, stamp_ns, round(sync_dt_ms, 3) AS dt_ms, rgb_encoding, rgb_width, rgb_height, \
             depth_encoding, depth_width, depth_height FROM frames ORDER BY session, frame",
        ],
    );
    assert_eq!(out.code, 0, "{out:?}");
    insta::assert_snapshot!(out.stdout);
}

#[test]
fn shipped_queries_run_on_a_run() {
    let (dir, run) = small_run();
    let q = concat!(env!("CARGO_MANIFEST_DIR"), "/queries");
    let out = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            run.to_str().unwrap(),
            "--format",
            "csv",
            "-f",
            &format!("{q}/frames_per_session.sql"),
        ],
    );
    assert_eq!(out.code, 0, "{out:?}");
    assert!(out.stdout.starts_with("session,frames,"), "{}", out.stdout);
    assert!(
        out.stdout.contains("\nnorth,3,") && out.stdout.contains("\nsouth,3,"),
        "{}",
        out.stdout
    );
    let out = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            run.to_str().unwrap(),
            "--format",
            "csv",
            "-f",
            &format!("{q}/unpaired_messages.sql"),
        ],
    );
    assert_eq!(out.code, 0, "{out:?}");
    assert!(out.stdout.contains("north,rgb,"), "{}", out.stdout);
    for f in std::fs::read_dir(q).unwrap().flatten() {
        // The experiments' queries need an experiment's tables: tests/it/learning.rs runs them.
        if ["table1.sql", "claims.sql", "adaptation.sql"]
            .contains(&f.file_name().to_str().unwrap_or(""))
        {
            continue;
        }
        let out = cli(
            dir.path(),
            &[
                "sql",
                "--run",
                run.to_str().unwrap(),
                "-f",
                f.path().to_str().unwrap(),
            ],
        );
        assert_eq!(out.code, 0, "{}: {}", f.path().display(), out.stderr);
    }
}

#[test]
fn formats_and_output_files() {
    let (dir, run) = small_run();
    let r = run.to_str().unwrap();
    let q = "SELECT session, count(*) AS n FROM frames GROUP BY session ORDER BY session";
    let json = cli(dir.path(), &["sql", "--run", r, "--format", "json", q]);
    assert_eq!(
        json.stdout,
        "{\"session\":\"north\",\"n\":3}\n{\"session\":\"south\",\"n\":3}\n"
    );
    let table = cli(dir.path(), &["sql", "--run", r, q]);
    assert!(table.stdout.contains("| north   | 3 |"), "{}", table.stdout);
    let out_file = dir.path().join("out.csv");
    let o = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            r,
            "--format",
            "csv",
            "--out",
            out_file.to_str().unwrap(),
            q,
        ],
    );
    assert_eq!(o.code, 0);
    assert_eq!(
        std::fs::read_to_string(out_file).unwrap(),
        "session,n\nnorth,3\nsouth,3\n"
    );
    // The run can be named by its pipeline file too.
    let o = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            dir.path().join("pipeline.yaml").to_str().unwrap(),
            "--format",
            "csv",
            "SELECT count(*) AS n FROM frames_unpaired",
        ],
    );
    assert_eq!(o.stdout, "n\n1\n");
}

#[test]
fn query_errors_are_reported_not_panicked() {
    let (dir, run) = small_run();
    let r = run.to_str().unwrap();
    let o = cli(dir.path(), &["sql", "--run", r, "SELECT nope FROM frames"]);
    assert_eq!(o.code, 1);
    assert!(o.stderr.contains("nope"), "{}", o.stderr);
    let o = cli(
        dir.path(),
        &["sql", "--run", dir.path().to_str().unwrap(), "SELECT 1"],
    );
    assert_eq!(o.code, 2);
    assert!(o.stderr.contains("no manifest.json"), "{}", o.stderr);
}

#[test]
fn queries_are_bounded_in_time_and_memory() {
    let (dir, run) = small_run();
    let r = run.to_str().unwrap();
    // A query that would run for hours is stopped at its limit.
    let started = std::time::Instant::now();
    let o = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            r,
            "--timeout",
            "1",
            "SELECT count(*) FROM generate_series(1, 1000000000000)",
        ],
    );
    assert_eq!(o.code, 1, "{o:?}");
    assert!(
        o.stderr.contains("time limit of 1 s") && o.stderr.contains("--timeout"),
        "{}",
        o.stderr
    );
    // Generous: only a hang fails this.
    assert!(started.elapsed().as_secs() < 60, "the timeout stopped it");
    // One that needs more than the memory pool fails, naming the limit and the option.
    let o = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            r,
            "--memory-limit",
            "1MiB",
            "SELECT array_agg(value) FROM generate_series(1, 10000000)",
        ],
    );
    assert_eq!(o.code, 1, "{o:?}");
    assert!(
        o.stderr.contains("memory than its limit of 1.0 MiB")
            && o.stderr.contains("--memory-limit"),
        "{}",
        o.stderr
    );
    // Within the limits, the same command answers.
    let o = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            r,
            "--timeout",
            "60",
            "--memory-limit",
            "1GiB",
            "SELECT count(*) AS n FROM frames",
            "--format",
            "csv",
        ],
    );
    assert_eq!(o.code, 0, "{o:?}");
    assert_eq!(o.stdout, "n\n6\n");
    for (flag, bad) in [
        ("--timeout", "0"),
        ("--timeout", "soon"),
        ("--memory-limit", "lots"),
        ("--memory-limit", "4XB"),
    ] {
        let o = cli(dir.path(), &["sql", "--run", r, flag, bad, "SELECT 1"]);
        assert_eq!(o.code, 2, "{flag} {bad}: {o:?}");
        assert!(o.stderr.contains(bad), "{}", o.stderr);
    }
}

#[test]
fn readers_see_the_last_committed_tables_while_a_run_rewrites_them() {
    let (dir, run) = small_run();
    let r = run.to_str().unwrap();
    // Two pipelines on one run directory: both sessions, and one (the other's partitions are
    // removed). Runs of the two, one after the other, change every table's rows.
    let both = dir.path().join("pipeline.yaml");
    let one = dir.path().join("pipeline_one.yaml");
    let text = std::fs::read_to_string(&both).unwrap();
    std::fs::write(&one, text.replace("*.mcap", "north.mcap")).unwrap();
    let start = |p: &std::path::Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_reachflow"))
            .args(["run", p.to_str().unwrap(), "--progress", "quiet"])
            .current_dir(dir.path())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("start the run")
    };
    let count = "SELECT (SELECT count(*) FROM detections) AS d, (SELECT count(*) FROM labels) AS l, \
                 (SELECT count(*) FROM frames) AS f, (SELECT count(*) FROM frame_quality) AS q";
    let mut writer = Some(start(&one));
    let mut runs = 1;
    let mut reads = 0;
    let out = dir.path().join("export");
    while reads < 40 || writer.is_some() {
        let o = cli(dir.path(), &["sql", "--run", r, "--format", "csv", count]);
        assert_eq!(o.code, 0, "a query while the run writes: {o:?}");
        let o = cli(
            dir.path(),
            &[
                "export",
                r,
                "--table",
                "labels",
                "--out",
                out.to_str().unwrap(),
            ],
        );
        assert_eq!(o.code, 0, "an export while the run writes: {o:?}");
        reads += 1;
        if let Some(w) = writer.as_mut()
            && let Ok(Some(status)) = w.try_wait()
        {
            assert!(status.success(), "the run failed beside the readers");
            runs += 1;
            writer = (reads < 40).then(|| start(if runs % 2 == 0 { &both } else { &one }));
        }
    }
    assert!(runs >= 3, "{runs} runs beside {reads} reads");
    // The readers' snapshots are gone with them.
    let left = std::fs::read_dir(run.join(".readers"))
        .map(|d| d.count())
        .unwrap_or(0);
    assert_eq!(left, 0, "snapshot folders left behind");
}

#[test]
fn exports_read_back_with_independent_readers() {
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
    let (dir, run) = small_run();
    let r = run.to_str().unwrap();
    let export = |args: &[&str]| {
        let mut all = vec!["export", r];
        all.extend_from_slice(args);
        cli(dir.path(), &all)
    };
    let expected = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            r,
            "--format",
            "csv",
            "SELECT count(*) AS n FROM frames",
        ],
    )
    .stdout;
    let n: usize = expected.lines().nth(1).unwrap().parse().unwrap();

    // Parquet, read with the parquet crate's own reader (not DataFusion).
    let out = dir.path().join("pq");
    let o = export(&["--table", "frames", "--out", out.to_str().unwrap()]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    assert!(
        o.stderr.contains(&format!("wrote {n} rows")),
        "{}",
        o.stderr
    );
    let f = std::fs::File::open(out.join("frames.parquet")).unwrap();
    let reader = ParquetRecordBatchReaderBuilder::try_new(f)
        .unwrap()
        .build()
        .unwrap();
    let (mut rows, mut sessions) = (0, std::collections::BTreeSet::new());
    for b in reader {
        let b = b.unwrap();
        rows += b.num_rows();
        let s = b.column_by_name("session").expect("session column");
        let s = arrow::compute::cast(s, &arrow::datatypes::DataType::Utf8).unwrap();
        let s = s
            .as_any()
            .downcast_ref::<arrow::array::StringArray>()
            .unwrap();
        sessions.extend(s.iter().flatten().map(str::to_string));
    }
    assert_eq!(rows, n);
    assert_eq!(sessions.into_iter().collect::<Vec<_>>(), ["north", "south"]);

    // CSV, Hive-partitioned by session: read as plain text.
    let out = dir.path().join("csv");
    let o = export(&[
        "--table",
        "frames",
        "--format",
        "csv",
        "--partition-by",
        "session",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    // A second export into the same folder replaces the first (it does not add files).
    let o = export(&[
        "--table",
        "frames",
        "--format",
        "csv",
        "--partition-by",
        "session",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    let mut csv_rows = 0;
    for part in ["session=north", "session=south"] {
        for f in std::fs::read_dir(out.join(part)).unwrap().flatten() {
            let text = std::fs::read_to_string(f.path()).unwrap();
            let mut lines = text.lines();
            let header = lines.next().unwrap();
            assert!(
                header.starts_with("frame,") && !header.contains("session"),
                "{header}"
            );
            csv_rows += lines.count();
        }
    }
    assert_eq!(csv_rows, n);

    // NDJSON: one object per line, read with serde_json.
    let out = dir.path().join("json");
    let o = export(&[
        "--table",
        "frames",
        "--format",
        "ndjson",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.code, 0, "{}", o.stderr);
    let text = std::fs::read_to_string(out.join("frames.ndjson")).unwrap();
    let objs: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(objs.len(), n);
    assert!(
        objs.iter()
            .all(|o| o["frame"].is_u64() && o["session"].is_string())
    );

    // Mistakes are usage errors that name the choices.
    let o = export(&["--table", "nope", "--out", out.to_str().unwrap()]);
    assert_eq!(o.code, 2);
    assert!(
        o.stderr.contains("no table `nope`") && o.stderr.contains("frames"),
        "{}",
        o.stderr
    );
    let o = export(&[
        "--table",
        "frames",
        "--partition-by",
        "nope",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.code, 2);
    assert!(o.stderr.contains("no column `nope`"), "{}", o.stderr);

    // SQL's COPY writes the same way.
    let copy = dir.path().join("copy.csv");
    let o = cli(
        dir.path(),
        &[
            "sql",
            "--run",
            r,
            &format!(
                "COPY (SELECT session, count(*) AS n FROM frames GROUP BY session) TO '{}' STORED AS CSV OPTIONS ('format.has_header' 'true')",
                copy.display()
            ),
        ],
    );
    assert_eq!(o.code, 0, "{}", o.stderr);
    let text = std::fs::read_to_string(&copy).unwrap();
    assert!(
        text.starts_with("session,n\n") && text.lines().count() == 3,
        "{text}"
    );
}

#[test]
fn sql_and_export_never_change_the_runs_tables() {
    let (dir, run) = small_run();
    let r = run.to_str().unwrap();
    let count = || sql_csv(&run, "SELECT count(*) AS n FROM frames");
    let before = count();
    for sql in [
        "INSERT INTO frames SELECT * FROM frames",
        "CREATE TABLE copy AS SELECT * FROM frames",
        "DROP TABLE frames",
    ] {
        let o = cli(dir.path(), &["sql", "--run", r, sql]);
        assert_eq!(o.code, 1, "{sql}: {o:?}");
        assert!(
            o.stderr.contains("never changes them"),
            "{sql}: {}",
            o.stderr
        );
    }
    // COPY into a table's folder would add a file to the table; elsewhere it is an export.
    let copy_to = |target: &std::path::Path| {
        let sql = format!(
            "COPY (SELECT * FROM frames) TO '{}' STORED AS PARQUET",
            target.display()
        );
        cli(dir.path(), &["sql", "--run", r, &sql])
    };
    let inside = run.join("frames").join("extra.parquet");
    let roundabout = run
        .join("nope")
        .join("..")
        .join("frames")
        .join("extra.parquet");
    for target in [&inside, &roundabout] {
        let o = copy_to(target);
        assert_eq!(o.code, 1, "{o:?}");
        assert!(o.stderr.contains("table `frames`"), "{}", o.stderr);
    }
    assert!(!inside.exists());
    let outside = dir.path().join("copied.parquet");
    let o = copy_to(&outside);
    assert_eq!(o.code, 0, "{}", o.stderr);
    assert!(outside.is_file());
    // An export into the table's own folder would first clear it, however the path is spelt.
    let frames = run.join("frames");
    let roundabout = run.join("nope").join("..").join("frames");
    for out in [&frames, &roundabout] {
        let o = cli(
            dir.path(),
            &[
                "export",
                r,
                "--table",
                "frames",
                "--partition-by",
                "session",
                "--out",
                out.to_str().unwrap(),
            ],
        );
        assert_eq!(o.code, 2, "{o:?}");
        assert!(o.stderr.contains("of table `frames`"), "{}", o.stderr);
    }
    assert_eq!(count(), before);
}

#[test]
fn an_export_replaces_what_the_last_export_of_its_table_wrote_in_either_layout() {
    let (dir, run) = small_run();
    let r = run.to_str().unwrap();
    let out = dir.path().join("exports");
    let o = out.to_str().unwrap();
    let entries = || {
        let mut v: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| !n.starts_with('.'))
            .collect();
        v.sort();
        v
    };
    let export = |extra: &[&str]| {
        let mut args = vec!["export", r, "--table", "frames", "--out", o];
        args.extend_from_slice(extra);
        let x = cli(dir.path(), &args);
        assert_eq!(x.code, 0, "{x:?}");
    };
    // Another table's export in the same folder is left alone throughout.
    let x = cli(
        dir.path(),
        &["export", r, "--table", "frame_quality", "--out", o],
    );
    assert_eq!(x.code, 0, "{x:?}");
    export(&["--partition-by", "session"]);
    assert_eq!(
        entries(),
        ["frame_quality.parquet", "session=north", "session=south"]
    );
    // A plain export of the same table replaces the partition folders.
    export(&[]);
    assert_eq!(entries(), ["frame_quality.parquet", "frames.parquet"]);
    // And a partitioned one the plain file.
    export(&["--partition-by", "session"]);
    assert_eq!(
        entries(),
        ["frame_quality.parquet", "session=north", "session=south"]
    );
}
