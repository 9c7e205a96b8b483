//! The report end to end: a short recorded orchard session through every stage a report reads,
//! `reachflow run` with a `report:` section, then index.html and its files checked — every
//! section present, every image a real file, Table 1 with the paper beside us — and the page
//! rendered in headless Chromium, which must load every image.
//!
//! Chromium is Debian's `chromium` package; `.ci/run` installs it and sets
//! REACHFLOW_BROWSER_TEST=require, so there its absence fails the test. Elsewhere the browser
//! half is skipped with a message when no chromium is on PATH.

use std::path::Path;
use std::process::Command;

use crate::common::{cli, pipeline, sql_csv, tmp};
use reachflow::sim::{SessionSpec, write_session};

const STAGES: &str = "stages:
  - {id: detections, kind: detect, inputs: [frames]}
  - {id: candidates, kind: depth, inputs: [detections], mapping: registered}
  - {id: points, kind: project, inputs: [candidates]}
  - {id: features, kind: featurize, inputs: [points]}
  - {id: labels, kind: label, inputs: [points], urdf: URDF}
  - {id: envelope, kind: envelope, inputs: [labels], urdf: URDF, step_deg: 3.0}
  - {id: candidates_scale, kind: depth, inputs: [detections], mapping: scale}
  - {id: points_scale, kind: project, inputs: [candidates_scale]}
  - {id: perception_eval, kind: perception_eval, inputs: [points, points_scale]}
  - {id: reach_overlays, kind: overlays, inputs: [points, labels], every_n_frames: 2, max_per_session: 3}
experiments:
  - id: al
    kind: active_learning
    inputs: [features, labels]
    repetitions: 3
    labelled: 60
    test_fraction: 0.25
    heldout: 20
    trees: 10
    committee: {members: 3, trees: 5}
    protocol_a: {initial_sizes: [10], budgets: [5, 10], heldout_every: 5}
    protocol_b: {pool: null, batch: 5, rounds: 2}
  - id: filter_eval
    kind: filter_eval
    inputs: [features, labels]
    repetitions: 3
    labelled: 60
    test_fraction: 0.25
    heldout: 20
    trees: 10
    initial: 10
    queries: 10
    cost_sample: 10
    urdf: URDF
report:
  title: Report test
";

/// The `src` of every `<img>` in `html`.
fn image_sources(html: &str) -> Vec<String> {
    html.split("<img src=\"")
        .skip(1)
        .filter_map(|s| s.split('"').next())
        .map(str::to_string)
        .collect()
}

fn chromium() -> Option<&'static str> {
    ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|b| {
            Command::new(b)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        })
}

/// Load `index` in headless Chromium and return the `data-images` and `data-broken` attributes
/// the page's own script sets on `<body>` once everything has loaded.
fn browser_check(browser: &str, index: &Path, profile: &Path) -> (String, String) {
    // `timeout` (coreutils) so a browser that never exits fails the test instead of hanging it.
    let o = Command::new("timeout")
        .args(["120", browser])
        .args([
            "--headless",
            "--disable-dev-shm-usage",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-extensions",
            &format!("--user-data-dir={}", profile.display()),
            "--virtual-time-budget=5000",
            "--dump-dom",
        ])
        .arg(format!("file://{}", index.display()))
        .output()
        .expect("run chromium");
    let dom = String::from_utf8_lossy(&o.stdout).into_owned();
    let attr = |name: &str| {
        dom.split(&format!("{name}=\""))
            .nth(1)
            .and_then(|s| s.split('"').next())
            .map(str::to_string)
            .unwrap_or_else(|| {
                panic!(
                    "no {name} on <body>: the page's script did not run\nstderr: {}\n{}",
                    String::from_utf8_lossy(&o.stderr),
                    &dom[..dom.len().min(2000)]
                )
            })
    };
    (attr("data-images"), attr("data-broken"))
}

#[test]
fn the_report_shows_every_section_and_every_image_loads_in_a_browser() {
    let d = tmp();
    std::fs::create_dir_all(d.path().join("bags")).unwrap();
    let spec = SessionSpec::kinect("orchard-report", 10, 2027);
    write_session(&d.path().join("bags/orchard-report.mcap"), &spec, &|_| {}).unwrap();
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/arms/orchard_pprrr.urdf")
        .display()
        .to_string();
    let p = pipeline(d.path(), "", &STAGES.replace("URDF", &urdf));
    let o = cli(
        d.path(),
        &["run", &p.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    let report = d.path().join("run/report");
    let index = report.join("index.html");
    assert!(
        o.stdout.contains("report →") && index.is_file(),
        "the run did not write its report: {}",
        o.stdout
    );
    let html = std::fs::read_to_string(&index).unwrap();
    assert!(html.contains("<title>Report test</title>"));
    for section in [
        "Learning curves (<code>al</code>)",
        "Table 1 (<code>al</code>)",
        "Claims of the paper (<code>al</code>, labels <code>labels</code>)",
        "Table 1 on every oracle, beside the paper",
        "Workspace envelope (<code>envelope</code>)",
        "A qualitative frame",
        "Perception against ground truth (<code>perception_eval</code>)",
        "Reachability labels (<code>labels</code>)",
        "The learned filter before IK (<code>filter_eval</code>)",
    ] {
        assert!(html.contains(section), "no section `{section}`");
    }
    assert!(
        !html.contains("Not in this run"),
        "nothing should be missing"
    );
    assert!(
        !html.contains("http://") && !html.contains("https://"),
        "the page must not need a network"
    );
    // Learning curves: protocol A's initial size with every strategy and entropy against
    // random, protocol B on test and held-out (4); envelope views (3); the qualitative frame;
    // perception (2); reasons; the filter (2).
    let images = image_sources(&html);
    assert_eq!(images.len(), 13, "{images:?}");
    for src in &images {
        assert!(
            !src.contains('/') && !src.contains(".."),
            "{src} leaves the report"
        );
        let f = report.join(src);
        let bytes = std::fs::read(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        assert!(bytes.starts_with(b"\x89PNG"), "{src} is not a PNG");
    }
    // Every other link (SVGs, Table 1's files) is a file in the report too.
    let links: Vec<&str> = html
        .split("<a href=\"")
        .skip(1)
        .filter_map(|s| s.split('"').next())
        .filter(|l| !l.starts_with('#'))
        .collect();
    assert!(links.len() >= 13, "{links:?}");
    for l in &links {
        assert!(report.join(l).is_file(), "link {l} has no file");
    }

    // Table 1: our protocol A cells (initial 10 after 5 and 10 queries) with the paper's
    // columns; the paper has numbers only for its own budgets, so they are empty here.
    let csv = std::fs::read_to_string(report.join("al_table1.csv")).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("queries,initial,seeds,random_mean_pct,random_ci95_pct,"));
    assert!(header.ends_with("paper_qbc,paper_entropy,paper_margin,paper_uncertainty"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 2, "{csv}");
    assert!(
        rows[0].starts_with("5,10,3,") && rows[1].starts_with("10,10,3,"),
        "{csv}"
    );
    let md = std::fs::read_to_string(report.join("al_table1.md")).unwrap();
    assert!(md.contains("| Queries | Initial | Seeds | random |") && md.contains(" ± "));

    // The qualitative frame is the overlay with the most labelled candidates.
    let run = d.path().join("run");
    let best = sql_csv(
        &run,
        "SELECT reachable, unreachable FROM reach_overlays \
         ORDER BY reachable + unreachable DESC, least(reachable, unreachable) DESC, session, frame \
         LIMIT 1",
    );
    let best: Vec<&str> = best.lines().nth(1).unwrap().split(',').collect();
    assert!(
        html.contains(&format!(
            "{} reachable apples in cyan, {} unreachable in purple",
            best[0], best[1]
        )),
        "the qualitative frame is not the one with the most labelled candidates ({best:?})"
    );

    // `reachflow report` writes the same page on demand, from any working directory.
    let again = cli(&run, &["report", "."]);
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert!(again.stdout.contains("index.html"), "{}", again.stdout);
    let html_again = std::fs::read_to_string(&index).unwrap();
    assert!(html_again.contains("<title>Report test</title>"));
    assert_eq!(image_sources(&html_again), images);

    match chromium() {
        Some(browser) => {
            let (count, broken) = browser_check(browser, &index, &d.path().join("chromium"));
            assert_eq!(
                count,
                images.len().to_string(),
                "images seen by the browser"
            );
            assert_eq!(broken, "", "images that did not load in the browser");
        }
        None if std::env::var("REACHFLOW_BROWSER_TEST").as_deref() == Ok("require") => {
            panic!(
                "REACHFLOW_BROWSER_TEST=require but no chromium on PATH (apt-get install chromium)"
            )
        }
        None => eprintln!(
            "skipping the browser half of the report test: no chromium on PATH \
             (apt-get install chromium; .ci/run does)"
        ),
    }
}
