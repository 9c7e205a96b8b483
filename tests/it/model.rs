//! `reachflow model export` and `reachflow predict` on a model fitted here.

use std::io::Write;
use std::process::{Command, Stdio};

use crate::common::{cli, tmp};
use reachflow::learn::forest::{Dataset, Forest, ForestConfig};

/// A two-feature model: reachable when a + b < 1, fitted on a grid; saved as `model.json`.
fn model(dir: &std::path::Path) -> Forest {
    let mut x = Vec::new();
    let mut y = Vec::new();
    for i in 0..20 {
        for j in 0..20 {
            let (a, b) = (i as f64 / 19.0, j as f64 / 19.0);
            x.extend([a, b]);
            y.push((a + b < 1.0) as u32);
        }
    }
    let data = Dataset {
        x: &x,
        n_features: 2,
        y: &y,
    };
    let f = Forest::fit(data, 2, &ForestConfig::default()).expect("fit");
    f.save(&dir.join("model.json")).expect("save");
    f
}

#[test]
fn predict_scores_csv_and_stdin_candidates_and_names_a_bad_row() {
    let d = tmp();
    let f = model(d.path());
    std::fs::write(
        d.path().join("c.csv"),
        "candidate_id,b,a\n11,0.1,0.2\n12,0.9,0.8\n",
    )
    .unwrap();
    let o = cli(
        d.path(),
        &["predict", "model.json", "c.csv", "--features", "a,b"],
    );
    assert_eq!(o.code, 0, "{}", o.stderr);
    let want = f.predict_proba(&[0.2, 0.1, 0.8, 0.9]).unwrap();
    let lines: Vec<&str> = o.stdout.lines().collect();
    assert_eq!(lines[0], "candidate_id,p_reachable,keep");
    for (line, (id, p)) in lines[1..].iter().zip([(11, want[1]), (12, want[3])]) {
        let cells: Vec<&str> = line.split(',').collect();
        assert_eq!(cells[0], id.to_string());
        assert_eq!(cells[1].parse::<f64>().unwrap(), p);
        assert_eq!(cells[2], (p >= 0.5).to_string());
    }
    assert_eq!(lines.len(), 3);
    assert!(want[1] > 0.5 && want[3] < 0.5, "{want:?}");

    // NDJSON on stdin; ids are the rows' numbers when there is no candidate_id.
    let mut child = Command::new(env!("CARGO_BIN_EXE_reachflow"))
        .args([
            "predict",
            "model.json",
            "--features",
            "a,b",
            "--format",
            "json",
        ])
        .current_dir(d.path())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(b"{\"a\": 0.2, \"b\": 0.1}\n\n{\"a\": 0.8, \"b\": 0.9}\n")
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.starts_with("{\"candidate_id\":0,"), "{text}");
    assert!(text.contains("{\"candidate_id\":1,"), "{text}");

    // A missing value names the row, its line and the column; nothing is written.
    std::fs::write(d.path().join("bad.csv"), "a,b\n0.1,0.2\n0.3,\n").unwrap();
    let o = cli(
        d.path(),
        &[
            "predict",
            "model.json",
            "bad.csv",
            "--features",
            "a,b",
            "--out",
            "p.csv",
        ],
    );
    assert_eq!(o.code, 1);
    assert!(
        o.stderr
            .contains("bad.csv: row 1 (line 3), column `b`: no value"),
        "{}",
        o.stderr
    );
    assert!(!d.path().join("p.csv").exists());
    // The wrong number of features is a usage error.
    let o = cli(d.path(), &["predict", "model.json", "c.csv"]);
    assert_eq!(o.code, 2);
    assert!(
        o.stderr.contains("the model takes 2 features"),
        "{}",
        o.stderr
    );
}

#[test]
fn model_export_writes_an_onnx_file_with_the_feature_names() {
    let d = tmp();
    model(d.path());
    let o = cli(
        d.path(),
        &[
            "model",
            "export",
            "model.json",
            "--out",
            "m.onnx",
            "--features",
            "a,b",
        ],
    );
    assert_eq!(o.code, 0, "{}", o.stderr);
    assert!(o.stdout.contains("float32 [N, 2] (a, b)"), "{}", o.stdout);
    let bytes = std::fs::read(d.path().join("m.onnx")).unwrap();
    let m = <tract_onnx::pb::ModelProto as prost::Message>::decode(bytes.as_slice()).unwrap();
    let meta: Vec<(&str, &str)> = m
        .metadata_props
        .iter()
        .map(|p| (p.key.as_str(), p.value.as_str()))
        .collect();
    assert!(meta.contains(&("feature_names", "a,b")), "{meta:?}");
    assert_eq!(m.producer_name, "reachflow");
    let o = cli(
        d.path(),
        &["model", "export", "model.json", "--out", "m.onnx"],
    );
    assert_eq!(o.code, 2);
    assert!(o.stderr.contains("--features"), "{}", o.stderr);
}
