//! The arm and its labels end to end: a short recorded orchard session through detect → depth →
//! project → label (both oracles) → envelope, checked with SQL and against the URDF's own
//! forward kinematics.

use std::path::Path;

use crate::common::{cli, pipeline, sql_csv, tmp};
use reachflow::arm::{Chain, tip_error};
use reachflow::sim::{SessionSpec, write_session};

fn reference_urdf() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/arms/orchard_pprrr.urdf")
}

fn stages(urdf: &Path) -> String {
    format!(
        "stages:
  - id: detections
    kind: detect
    inputs: [frames]
  - id: candidates
    kind: depth
    inputs: [detections]
  - id: points
    kind: project
    inputs: [candidates]
  - id: features
    kind: featurize
    inputs: [points]
  - id: labels
    kind: label
    inputs: [points]
    urdf: {u}
  - id: labels_numeric
    kind: label
    inputs: [points]
    oracle: numeric
    urdf: {u}
  - id: labels_corridor
    kind: label
    inputs: [points]
    collision: corridor
    urdf: {u}
  - id: envelope
    kind: envelope
    inputs: [labels]
    urdf: {u}
    step_deg: 1.0
    cell_m: 0.02
",
        u = urdf.display()
    )
}

fn rows(csv: &str) -> Vec<Vec<String>> {
    csv.lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

#[test]
fn labels_follow_the_arm_and_the_oracles_agree() {
    let d = tmp();
    std::fs::create_dir_all(d.path().join("bags")).unwrap();
    let spec = SessionSpec::kinect("orchard-l", 4, 2026);
    write_session(&d.path().join("bags/orchard-l.mcap"), &spec, &|_| {}).unwrap();
    let arm = d.path().join("arm.urdf");
    std::fs::copy(reference_urdf(), &arm).unwrap();
    let p = pipeline(d.path(), "", &stages(&arm));
    let o = cli(
        d.path(),
        &["run", &p.display().to_string(), "--progress", "quiet"],
    );
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    let run = d.path().join("run");

    // One label per accepted candidate (the features table), every reason a known word (the
    // paper's oracle never blames the scene), the reachable flag the same as the reason, q
    // present exactly when the arm's limits allow one; under the corridor oracle a blocked
    // candidate has something in its corridor.
    let c = sql_csv(
        &run,
        "SELECT (SELECT count(*) FROM labels) = (SELECT count(*) FROM features) AS c0, \
         (SELECT count(*) FROM labels) AS c1, \
         (SELECT count(*) FROM labels WHERE reason NOT IN ('reachable','x_travel','out_of_reach',\
            'joint_limit','joint_margin','arm_clearance')) AS c2, \
         (SELECT count(*) FROM labels WHERE reachable <> (reason = 'reachable')) AS c3, \
         (SELECT count(*) FROM labels WHERE (q1 IS NULL) <> (reason IN ('x_travel','out_of_reach','joint_limit'))) AS c4, \
         (SELECT count(*) FROM labels WHERE oracle <> 'analytic' OR oracle_ns = 0) AS c5, \
         (SELECT count(*) FROM labels WHERE reason = 'x_travel' AND p_arm_x BETWEEN 0 AND 1.5) AS c6, \
         (SELECT count(*) FROM labels_corridor WHERE reason = 'blocked_fruit' AND blocking_fruit = 0) AS c7, \
         (SELECT count(*) FROM labels_corridor WHERE reason = 'blocked_canopy' AND blocking_points <= 25) AS c8, \
         (SELECT count(*) FROM labels WHERE reachable) AS c9, \
         (SELECT count(*) FROM labels_corridor WHERE reason NOT IN ('reachable','x_travel',\
            'out_of_reach','joint_limit','blocked_fruit','blocked_canopy')) AS c10, \
         (SELECT count(*) FROM labels a JOIN labels_corridor b ON a.candidate_id = b.candidate_id \
            WHERE a.reason <> b.reason AND b.reason IN ('x_travel','out_of_reach','joint_limit')) AS c11",
    );
    let r = &rows(&c)[0];
    assert_eq!(r[0], "true", "{c}");
    let n: usize = r[1].parse().unwrap();
    assert!(n >= 30, "{c}");
    assert_eq!(&r[2..9], &["0", "0", "0", "0", "0", "0", "0"], "{c}");
    let reachable: usize = r[9].parse().unwrap();
    assert!(reachable > 0 && reachable < n, "{c}");
    // The two oracles share the arm's limits: what one finds beyond them, so does the other.
    assert_eq!(&r[10..12], &["0", "0"], "{c}");

    // Every stored q is within the URDF's limits and puts the tip on the candidate with the
    // gripper horizontal.
    let chain = Chain::from_urdf_file(&arm).unwrap();
    let qs = sql_csv(
        &run,
        "SELECT p_arm_x, p_arm_y, p_arm_z, q1, q2, q3, q4, q5 FROM labels WHERE q1 IS NOT NULL",
    );
    let qs = rows(&qs);
    assert!(!qs.is_empty());
    for row in &qs {
        let v: Vec<f64> = row.iter().map(|s| s.parse().unwrap()).collect();
        let (t, q) = ([v[0], v[1], v[2]], &v[3..8]);
        assert!(chain.within_limits(q, 1e-9), "{row:?}");
        let (d, pitch) = tip_error(&chain, q, t);
        assert!(d <= 1e-3 && pitch <= 1e-3, "{row:?}: {d} m, {pitch} rad");
    }

    // The numeric oracle agrees with the analytic one on (almost) every candidate, margins
    // included.
    let agree = sql_csv(
        &run,
        "SELECT count(*), sum(CASE WHEN a.reachable = b.reachable THEN 1 ELSE 0 END), \
         sum(CASE WHEN b.oracle = 'numeric' THEN 1 ELSE 0 END) \
         FROM labels a JOIN labels_numeric b ON a.candidate_id = b.candidate_id",
    );
    let a = &rows(&agree)[0];
    let (total, same, numeric): (f64, f64, f64) = (
        a[0].parse().unwrap(),
        a[1].parse().unwrap(),
        a[2].parse().unwrap(),
    );
    assert_eq!(total, n as f64);
    assert_eq!(numeric, total);
    assert!(same / total >= 0.98, "{agree}");

    // The envelope: three views as PNG and SVG, and its cells queryable.
    for v in ["top", "side", "front"] {
        for ext in ["png", "svg"] {
            let f = run.join(format!("_envelope/envelope/{v}.{ext}"));
            assert!(
                f.metadata().map(|m| m.len() > 1000).unwrap_or(false),
                "{}",
                f.display()
            );
        }
    }
    let views = sql_csv(
        &run,
        "SELECT view, count(*) > 100, max(h_m) FROM envelope GROUP BY view ORDER BY view",
    );
    let views = rows(&views);
    assert_eq!(views.len(), 3, "{views:?}");
    assert!(views.iter().all(|v| v[1] == "true"), "{views:?}");

    // A second run is fully cached; editing the URDF re-runs the arm stages only.
    let again = |what: &str| {
        let o = cli(
            d.path(),
            &["run", &p.display().to_string(), "--progress", "lines"],
        );
        assert_eq!(o.code, 0, "{what}: {}", o.stderr);
        format!("{}{}", o.stdout, o.stderr)
    };
    let out = again("cached");
    assert!(!out.contains(" ran in "), "{out}");
    let text = std::fs::read_to_string(&arm).unwrap();
    std::fs::write(&arm, format!("{text}\n<!-- edited -->\n")).unwrap();
    let out = again("edited arm");
    let ran: Vec<&str> = out
        .lines()
        .filter(|l| l.contains(" ran in "))
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert_eq!(
        ran,
        ["labels", "labels_numeric", "labels_corridor", "envelope"],
        "{out}"
    );
}
