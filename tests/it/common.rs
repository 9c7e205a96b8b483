//! Shared helpers: small recorded sessions, pipeline files in temp dirs, running the CLI.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use reachflow::sim::{SessionSpec, write_session};

/// A temporary directory that lives as long as the value.
pub fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

/// A small session (64×48 colour, 32×24 depth) so tests stay fast; the reader doesn't care
/// about sizes.
pub fn small_spec(name: &str, frames: u32) -> SessionSpec {
    let mut s = SessionSpec::kinect(name, frames, 11);
    s.rgb_size = (64, 48);
    s.depth_size = (32, 24);
    s.scene = reachflow::sim::SceneKind::Pattern;
    s
}

/// Record `spec` into `dir/<name>.mcap`.
pub fn write_bag(dir: &Path, spec: &SessionSpec) -> PathBuf {
    let path = dir.join(format!("{}.mcap", spec.name));
    write_session(&path, spec, &|_| {}).expect("write session");
    path
}

/// Write a pipeline file `dir/pipeline.yaml` whose single mcap source reads `dir/bags/*.mcap`
/// and whose run directory is `dir/run`; `extra` is appended (stages etc.).
pub fn pipeline(dir: &Path, source_extra: &str, extra: &str) -> PathBuf {
    let text = format!(
        "name: test\nrun_dir: {run}\nsources:\n  - id: frames\n    kind: mcap\n    paths: [\"{bags}/*.mcap\"]\n{source_extra}{extra}",
        run = dir.join("run").display(),
        bags = dir.join("bags").display(),
    );
    let p = dir.join("pipeline.yaml");
    std::fs::write(&p, text).expect("write pipeline");
    p
}

/// The output of one CLI invocation.
#[derive(Debug)]
pub struct Out {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

/// Run the reachflow binary with `args` in `cwd`.
pub fn cli(cwd: &Path, args: &[&str]) -> Out {
    let o = Command::new(env!("CARGO_BIN_EXE_reachflow"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run reachflow");
    Out {
        code: o.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

/// Run a SQL query against a run directory and return CSV.
pub fn sql_csv(run: &Path, query: &str) -> String {
    let o = cli(
        run.parent().unwrap_or(run),
        &[
            "sql",
            "--run",
            &run.display().to_string(),
            "--format",
            "csv",
            query,
        ],
    );
    assert_eq!(o.code, 0, "sql failed: {}", o.stderr);
    o.stdout
}
