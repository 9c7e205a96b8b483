//! Perception stages end to end on a short recorded orchard session (full-size Kinect images):
//! detect → depth (both mappings) → project → featurize → perception_eval → overlays, checked the
//! way a user would check them with SQL.

use crate::common::{cli, pipeline, sql_csv, tmp};
use reachflow::sim::{SessionSpec, write_session};

const STAGES: &str = "stages:
  - id: detections
    kind: detect
    inputs: [frames]
  - id: candidates
    kind: depth
    inputs: [detections]
    mapping: registered
  - id: points
    kind: project
    inputs: [candidates]
  - id: features
    kind: featurize
    inputs: [points]
  - id: candidates_scale
    kind: depth
    inputs: [detections]
    mapping: scale
  - id: points_scale
    kind: project
    inputs: [candidates_scale]
  - id: perception_eval
    kind: perception_eval
    inputs: [points, points_scale]
  - id: overlays
    kind: overlays
    inputs: [candidates]
    every_n_frames: 2
    max_per_session: 2
";

fn value(csv: &str) -> String {
    csv.lines().nth(1).unwrap_or("").trim().to_string()
}

fn num(csv: &str) -> f64 {
    value(csv).parse().unwrap_or(f64::NAN)
}

#[test]
fn perception_stages_measure_up_against_ground_truth() {
    let d = tmp();
    std::fs::create_dir_all(d.path().join("bags")).unwrap();
    let spec = SessionSpec::kinect("orchard-a", 4, 2026);
    write_session(&d.path().join("bags/orchard-a.mcap"), &spec, &|_| {}).unwrap();
    let p = pipeline(d.path(), "", STAGES);
    let o = cli(
        d.path(),
        &["run", &p.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    let run = d.path().join("run");

    // Apples are found in every frame, boxes are inside the image, confidences above 0.5.
    let per_frame = sql_csv(
        &run,
        "SELECT min(n) FROM (SELECT frame, count(*) AS n FROM detections GROUP BY frame)",
    );
    assert!(num(&per_frame) >= 3.0, "{per_frame}");
    let bad = sql_csv(
        &run,
        "SELECT count(*) FROM detections WHERE x0 < 0 OR y0 < 0 OR x1 > 1920 OR y1 > 1080 \
         OR x0 >= x1 OR y0 >= y1 OR confidence < 0.5 OR confidence > 1 OR detector <> 'color'",
    );
    assert_eq!(value(&bad), "0");

    // Every detection has a candidate row with a known status and a unique id.
    let counts = sql_csv(
        &run,
        "SELECT (SELECT count(*) FROM detections) = (SELECT count(*) FROM candidates), \
         (SELECT count(DISTINCT candidate_id) FROM candidates) = (SELECT count(*) FROM candidates), \
         (SELECT count(*) FROM candidates WHERE status NOT IN ('ok','boundary','no_depth','out_of_range','too_small'))",
    );
    assert_eq!(counts.lines().nth(1), Some("true,true,0"), "{counts}");

    // Points follow the pinhole model and the paper's arm transform.
    let geom = sql_csv(
        &run,
        "SELECT max(abs(p_arm_x - p_cam_x - 0.76) + abs(p_arm_y - p_cam_y - 0.44) \
                + abs(p_arm_z - p_cam_z - 0.485) + abs(p_cam_x - (u - 959.5) * z_m / 1081.37)) \
         FROM points WHERE status = 'ok'",
    );
    assert!(num(&geom) < 1e-9, "{geom}");

    // Features: one row per ok point, definitions as in docs/design.md §6.
    let feats = sql_csv(
        &run,
        "SELECT (SELECT count(*) FROM features) = (SELECT count(*) FROM points WHERE status = 'ok'), \
         max(abs(f_norm - sqrt(f_x*f_x + f_y*f_y + f_z*f_z)) + abs(f_azimuth - atan2(f_x, f_z))), \
         min(f_d_local) >= 0 AND max(f_d_local) <= 1 AND min(f_bbox_area) > 0 \
         FROM features",
    );
    let row: Vec<&str> = feats.lines().nth(1).unwrap_or("").split(',').collect();
    assert_eq!(row[0], "true", "{feats}");
    assert!(row[1].parse::<f64>().unwrap() < 1e-9, "{feats}");
    assert_eq!(row[2], "true", "{feats}");

    // Ground truth: most fully visible front-row apples are found, and the registered mapping
    // is far more accurate than the paper's scale mapping.
    let recall = sql_csv(
        &run,
        "SELECT avg(CASE WHEN outcome = 'tp' THEN 1.0 ELSE 0.0 END) FROM perception_eval \
         WHERE mapping = 'registered' AND outcome IN ('tp','fn') AND visible_fraction >= 0.9 \
         AND NOT next_row",
    );
    assert!(
        num(&recall) >= 0.6,
        "recall of fully visible apples: {recall}"
    );
    let err = sql_csv(
        &run,
        "SELECT median(CASE WHEN mapping = 'registered' THEN err_mm END), \
                median(CASE WHEN mapping = 'scale' THEN err_mm END) FROM perception_eval",
    );
    let e: Vec<f64> = err
        .lines()
        .nth(1)
        .unwrap_or("")
        .split(',')
        .map(|x| x.parse().unwrap_or(f64::NAN))
        .collect();
    assert!(
        e[0] < 20.0 && e[0] < e[1],
        "median 3-D error registered vs scale: {err}"
    );

    // Overlays: PNG files that exist.
    let pngs = sql_csv(&run, "SELECT png FROM overlays ORDER BY frame");
    let files: Vec<&str> = pngs.lines().skip(1).collect();
    assert_eq!(files.len(), 2, "{pngs}");
    for f in files {
        let bytes = std::fs::read(f).expect("overlay file");
        assert!(bytes.starts_with(b"\x89PNG"), "{f}");
    }

    // A second run reuses everything.
    let o = cli(
        d.path(),
        &["run", &p.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0);
    assert!(!o.stdout.contains(" ran "), "{}", o.stdout);
}

#[test]
fn bags_without_ground_truth_give_no_evaluation_rows() {
    // The test-pattern scene has no /sim/apples: every perception stage runs, the evaluation
    // stays empty.
    let d = tmp();
    std::fs::create_dir_all(d.path().join("bags")).unwrap();
    let mut spec = SessionSpec::kinect("no-tf", 2, 3);
    spec.rgb_size = (192, 108);
    spec.depth_size = (64, 53);
    spec.scene = reachflow::sim::SceneKind::Pattern;
    write_session(&d.path().join("bags/no-tf.mcap"), &spec, &|_| {}).unwrap();
    let p = pipeline(d.path(), "", STAGES);
    let o = cli(
        d.path(),
        &["run", &p.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{}", o.stderr);
    let n = sql_csv(
        &d.path().join("run"),
        "SELECT count(*) FROM perception_eval",
    );
    assert_eq!(value(&n), "0", "{n}");
}

#[test]
fn onnx_detector_runs_in_a_pipeline_and_bad_options_fail_once() {
    let d = tmp();
    std::fs::create_dir_all(d.path().join("bags")).unwrap();
    let mut spec = SessionSpec::kinect("onnx", 2, 5);
    spec.rgb_size = (320, 180);
    spec.depth_size = (128, 106);
    spec.scene = reachflow::sim::SceneKind::Pattern;
    write_session(&d.path().join("bags/onnx.mcap"), &spec, &|_| {}).unwrap();
    let model = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/onnx/coco80.onnx"
    );
    let stages = format!(
        "stages:\n  - id: detections\n    kind: detect\n    inputs: [frames]\n    detector: onnx\n    model: \"{model}\"\n    classes: [47]\n    min_confidence: 0.3\n"
    );
    let p = pipeline(d.path(), "", &stages);
    let o = cli(
        d.path(),
        &["run", &p.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{}", o.stderr);
    let rows = sql_csv(
        &d.path().join("run"),
        "SELECT count(*) > 0, min(class) = 'apple' AND max(class) = 'apple', \
         min(detector) = 'onnx', min(class_id) = 47 FROM detections",
    );
    assert_eq!(rows.lines().nth(1), Some("true,true,true,true"), "{rows}");

    // A class the model does not have is one clear error before any frame is read.
    let stages = stages.replace("classes: [47]", "classes: [80]");
    let p = pipeline(d.path(), "", &stages);
    let o = cli(
        d.path(),
        &["run", &p.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 1, "{}", o.stderr);
    assert!(
        o.stderr.contains("coco80.onnx") && o.stderr.contains("80"),
        "{}",
        o.stderr
    );
}
