//! Disk space: a recording that would not fit is refused before anything is written, and a disk
//! that fills up mid-run ends the run with a clear error and a consistent run directory.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::{cli, small_spec, tmp, write_bag};

#[test]
fn a_generate_that_does_not_fit_is_refused_before_anything_is_written() {
    let dir = tmp();
    let d = dir.path();
    let file = d.join("huge.yaml");
    std::fs::write(
        &file,
        format!(
            "name: huge\nrun_dir: {run}\nsources:\n  - id: frames\n    kind: mcap\n    \
             paths: [\"{data}/*.mcap\"]\n    generate: {{sessions: 1000000, \
             frames_per_session: 1000000000, out_dir: {data}}}\n",
            run = d.join("run").display(),
            data = d.join("data").display()
        ),
    )
    .unwrap();
    for cmd in ["validate", "run"] {
        let o = cli(d, &[cmd, file.to_str().unwrap()]);
        assert_eq!(o.code, 2, "{cmd}: {o:?}");
        assert!(
            o.stderr.contains("would record 1000000 sessions")
                && o.stderr.contains("more than 16 EiB")
                && o.stderr.contains("free"),
            "{cmd}: {}",
            o.stderr
        );
    }
    assert!(
        !d.join("run").exists() && !d.join("data").exists(),
        "nothing was written"
    );
}

/// A tmpfs mounted for the test, unmounted when dropped.
struct Mount(PathBuf);

impl Mount {
    fn tmpfs(at: &Path, bytes: u64) -> Option<Mount> {
        std::fs::create_dir_all(at).ok()?;
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={bytes}"), "tmpfs"])
            .arg(at)
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Mount(at.to_path_buf()))
    }

    fn resize(&self, bytes: u64) {
        let ok = Command::new("mount")
            .args(["-o", &format!("remount,size={bytes}")])
            .arg(&self.0)
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "remount {}", self.0.display());
    }
}

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_disk_that_fills_mid_run_ends_it_clearly_and_keeps_what_was_written() {
    let dir = tmp();
    let d = dir.path();
    let bags = d.join("bags");
    std::fs::create_dir_all(&bags).unwrap();
    for (name, frames) in [("north", 6), ("south", 6), ("west", 6)] {
        write_bag(&bags, &small_spec(name, frames));
    }
    let disk = d.join("disk");
    // Room for the first tables, not for the previews' images.
    let Some(mount) = Mount::tmpfs(&disk, 160 * 1024) else {
        eprintln!("skipped: cannot mount a tmpfs here (needs root and a kernel that allows it)");
        return;
    };
    let run = disk.join("run");
    let file = d.join("pipeline.yaml");
    std::fs::write(
        &file,
        format!(
            "name: full\nrun_dir: {run}\nsources:\n  - id: frames\n    kind: mcap\n    \
             paths: [\"{bags}/*.mcap\"]\nstages:\n  - {{id: frame_quality, kind: frame_quality, \
             inputs: [frames]}}\n  - {{id: previews, kind: previews, inputs: [frames], \
             every_n_frames: 1, max_per_session: 6}}\n  - {{id: summary, kind: sql, inputs: \
             [frame_quality], query: \"SELECT session, count(*) AS n FROM frame_quality GROUP \
             BY session\"}}\n",
            run = run.display(),
            bags = bags.display()
        ),
    )
    .unwrap();
    let o = cli(d, &["run", file.to_str().unwrap(), "--progress", "quiet"]);
    assert_eq!(o.code, 1, "the run fails on the full disk: {o:?}");
    assert!(
        o.stderr.contains("No space left on device") && o.stderr.contains("the disk is full"),
        "{}",
        o.stderr
    );
    assert!(!o.stderr.contains("panicked"), "{}", o.stderr);
    // What the manifest lists is intact: every table it records reads back.
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("manifest.json")).unwrap())
            .expect("the manifest is whole JSON");
    for stage in m["stages"].as_object().unwrap().values() {
        for name in stage["tables"].as_object().unwrap().keys() {
            let q = format!("SELECT count(*) FROM {name}");
            let r = cli(d, &["sql", "--run", run.to_str().unwrap(), &q]);
            // The reader's snapshot is hard links: no room needed.
            assert_eq!(r.code, 0, "{name} after the full disk: {r:?}");
        }
    }
    // With room again, the same command finishes the run.
    mount.resize(64 * 1024 * 1024);
    let o = cli(d, &["run", file.to_str().unwrap(), "--progress", "quiet"]);
    assert_eq!(o.code, 0, "with room again: {o:?}");
    let r = cli(
        d,
        &[
            "sql",
            "--run",
            run.to_str().unwrap(),
            "--format",
            "csv",
            "SELECT sum(n) AS n FROM summary",
        ],
    );
    assert_eq!(r.stdout, "n\n18\n", "{r:?}");
}
