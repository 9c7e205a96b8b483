//! The orchard simulator as a user meets it: `reachflow simulate`, the recorded ground truth,
//! and the checks a reviewer would make on it.

use crate::common::{cli, sql_csv, tmp};

fn simulate(dir: &std::path::Path, out: &str, frames: &str, extra: &[&str]) -> crate::common::Out {
    let mut args = vec![
        "simulate",
        "--sessions",
        "1",
        "--frames-per-session",
        frames,
        "--seed",
        "5",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    let o = cli(dir, &args);
    assert_eq!(o.code, 0, "{o:?}");
    o
}

#[test]
fn simulate_is_byte_identical_for_a_seed_and_reports_its_speed() {
    let dir = tmp();
    let o = simulate(dir.path(), "a", "2", &[]);
    assert!(
        o.stdout.contains("simulated and recorded 2 frames in") && o.stdout.contains("frames/s"),
        "{}",
        o.stdout
    );
    simulate(dir.path(), "b", "2", &[]);
    let a = std::fs::read(dir.path().join("a/session-00.mcap")).unwrap();
    let b = std::fs::read(dir.path().join("b/session-00.mcap")).unwrap();
    assert!(a == b, "same seed, same bytes");
    let o = cli(
        dir.path(),
        &[
            "simulate",
            "--sessions",
            "1",
            "--frames-per-session",
            "2",
            "--seed",
            "6",
            "--out",
            "c",
        ],
    );
    assert_eq!(o.code, 0);
    assert!(
        std::fs::read(dir.path().join("c/session-00.mcap")).unwrap() != a,
        "another seed, another orchard"
    );
    let inspect = cli(dir.path(), &["inspect", "a/session-00.mcap"]);
    for t in [
        "/kinect2/hd/image_color/compressed",
        "/kinect2/sd/image_depth",
        "/kinect2/hd/camera_info",
        "/kinect2/sd/camera_info",
        "/tf_static",
        "/sim/apples",
    ] {
        assert!(
            inspect.stdout.contains(t),
            "{t} missing:\n{}",
            inspect.stdout
        );
    }
}

#[test]
fn ground_truth_boxes_centres_depth_and_occlusion_are_consistent() {
    let dir = tmp();
    simulate(dir.path(), "bags", "3", &[]);
    let run = dir.path().join("run");
    let p = dir.path().join("p.yaml");
    std::fs::write(
        &p,
        format!(
            "name: gt\nrun_dir: {}\nsources:\n  - id: frames\n    kind: mcap\n    paths: [\"{}/*.mcap\"]\nstages:\n  - id: gt\n    kind: gt_apples\n    inputs: [frames]\n  - id: quality\n    kind: frame_quality\n    inputs: [frames]\n",
            run.display(),
            dir.path().join("bags").display()
        ),
    )
    .unwrap();
    let o = cli(
        dir.path(),
        &["run", p.to_str().unwrap(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{o:?}");
    // Every box lies in the image and holds the projection of its apple's centre — unless the
    // centre is outside the image: such apples are in the truth because part of them shows.
    // Boxes are in pixel edges (the image spans 0..1920 × 0..1080); the projection is in pixel
    // centres, so half a pixel is added to it.
    let bad = sql_csv(
        &run,
        "SELECT count(*) AS bad FROM (SELECT *, 1081.37 * x_m / z_m + 960.0 AS u, 1081.37 * y_m / z_m + 540.0 AS v FROM gt) \
         WHERE x0 < 0 OR y0 < 0 OR x1 > 1920 OR y1 > 1080 OR x0 > x1 OR y0 > y1 \
         OR (u >= 0 AND u <= 1920 AND v >= 0 AND v <= 1080 \
             AND (u < x0 - 0.5 OR u > x1 + 0.5 OR v < y0 - 0.5 OR v > y1 + 0.5)) \
         OR ((u < 0 OR u > 1920 OR v < 0 OR v > 1080) AND (vis_x0 IS NULL OR visible_fraction = 0))",
    );
    assert_eq!(bad, "bad\n0\n");
    let edge = sql_csv(
        &run,
        "SELECT count(*) > 0 AS some FROM gt WHERE 1081.37 * x_m / z_m + 959.5 < 0 \
         OR 1081.37 * x_m / z_m + 959.5 > 1919 OR 1081.37 * y_m / z_m + 539.5 < 0 \
         OR 1081.37 * y_m / z_m + 539.5 > 1079",
    );
    assert_eq!(
        edge, "some\ntrue\n",
        "apples cut by the image edge are in the truth"
    );
    // Apples are 35–45 mm, the front row is 0.6–1.7 m away, the next row 4.4–5.5 m.
    let ranges = sql_csv(
        &run,
        "SELECT next_row, min(radius_m) >= 0.035 AND max(radius_m) <= 0.045 AS radius_ok, \
         min(z_m) > 0.6 AS near_ok, max(z_m) < CASE WHEN next_row THEN 5.5 ELSE 1.7 END AS far_ok \
         FROM gt GROUP BY next_row ORDER BY next_row",
    );
    assert_eq!(
        ranges,
        "next_row,radius_ok,near_ok,far_ok\nfalse,true,true,true\ntrue,true,true,true\n"
    );
    let rows = sql_csv(&run, "SELECT min(z_m) AS z FROM gt WHERE next_row");
    let next_min: f64 = rows.lines().nth(1).unwrap().parse().unwrap();
    assert!(next_min >= 2.9, "next row at {next_min} m");
    // 10–25 well visible front-row apples per frame, and leaves hide some apples partly.
    let counts = sql_csv(
        &run,
        "SELECT sum(CASE WHEN visible_fraction >= 0.5 AND NOT next_row THEN 1 ELSE 0 END) / 3.0 AS visible, \
         sum(CASE WHEN visible_fraction > 0 AND visible_fraction < 0.7 THEN 1 ELSE 0 END) AS occluded FROM gt",
    );
    let vals: Vec<f64> = counts
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    // A 3-frame sample of one session; queries/gt_visible_apples.sql gives the orchard-wide
    // figure (10–25 per frame is the target).
    assert!(
        (4.0..=35.0).contains(&vals[0]),
        "{vals:?} visible apples per frame"
    );
    assert!(vals[1] > 0.0, "no partly occluded apple");
    // Depth: some but not most pixels invalid (sky, range, dropouts).
    let q = sql_csv(
        &run,
        "SELECT min(depth_valid_frac) AS lo, max(depth_valid_frac) AS hi FROM quality",
    );
    let v: Vec<f64> = q
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(v[0] > 0.6 && v[1] < 0.995, "valid depth share {v:?}");
}

#[test]
fn simulate_writes_the_image_folder_layout_that_import_reads() {
    let dir = tmp();
    simulate(dir.path(), "kinect", "2", &["--layout", "folders"]);
    let k = dir.path().join("kinect");
    assert!(k.join("calibration/rgb.yaml").is_file());
    let session = std::fs::read_dir(&k)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("2025-")
        })
        .expect("a date-stamped session folder");
    let rgb = reachflow::io::folders::read_bmp(&session.join("rgb_000001.bmp")).unwrap();
    assert_eq!((rgb.width, rgb.height), (1920, 1080));
    let depth = reachflow::io::folders::read_depth_png(&session.join("depth_000001.png")).unwrap();
    assert_eq!((depth.width, depth.height), (512, 424));
    let o = cli(
        dir.path(),
        &[
            "import",
            "--rgb",
            "kinect/{session}/rgb_{frame}.bmp",
            "--depth",
            "kinect/{session}/depth_{frame}.png",
            "--rgb-calibration",
            "kinect/calibration/rgb.yaml",
            "--depth-calibration",
            "kinect/calibration/depth.yaml",
            "--out",
            "bags",
        ],
    );
    assert_eq!(o.code, 0, "{o:?}");
    assert!(o.stdout.contains(": 2 frames"), "{}", o.stdout);
}
