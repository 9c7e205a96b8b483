//! The build id: a hash of everything compiled into reachflow (its sources, the queries it
//! embeds, the manifest and the lock file), passed to the crate as `REACHFLOW_BUILD_ID`.
//!
//! A stage's cache key includes it, so a run made by one build is never taken as the output of
//! another: a changed constant (say a detector default) re-runs the stages, where the version
//! number alone would have kept their old tables. Cargo re-runs this script when any of those
//! files changes.
//!
//! FNV-1a (64 bits) is written out here rather than taken from a crate: it only has to tell
//! builds apart, and a build dependency would compile for the host a second time.
//!
//! It also gives the release binary's link its size flags ([`release_link_args`]).

use std::path::{Path, PathBuf};

/// What goes into the build: directories walked in full, and single files.
const DIRS: [&str; 2] = ["src", "queries"];
const FILES: [&str; 3] = ["Cargo.toml", "Cargo.lock", "build.rs"];

fn main() {
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let mut files: Vec<PathBuf> = FILES.iter().map(PathBuf::from).collect();
    for dir in DIRS {
        println!("cargo:rerun-if-changed={dir}");
        walk(&root, Path::new(dir), &mut files);
    }
    for file in FILES {
        println!("cargo:rerun-if-changed={file}");
    }
    // Sorted, so that the id does not depend on the order the file system lists them in.
    files.sort();
    let mut h = Fnv::default();
    for rel in &files {
        // A file that cannot be read (a lock file not made yet) counts as empty.
        let bytes = std::fs::read(root.join(rel)).unwrap_or_default();
        h.write(rel.to_string_lossy().replace('\\', "/").as_bytes());
        h.write(&(bytes.len() as u64).to_le_bytes());
        h.write(&bytes);
    }
    println!("cargo:rustc-env=REACHFLOW_BUILD_ID={:016x}", h.0);
    release_link_args();
}

/// On Linux, the release binary's DWARF (reachflow's line tables: file and line of each
/// reachflow frame in a panic's backtrace) is compressed (zlib, which std's backtrace, gdb and
/// perf read) and local symbols' names are left out of its symbol table. Together they take the
/// binary from 273 MB to about 192 MB. Backtraces still name and place every reachflow frame
/// (from the DWARF); frames of dependencies without debug info lose their names. For profiling
/// a release build with `perf`, `REACHFLOW_KEEP_SYMBOLS=1 cargo build --release` keeps them
/// all. Only the `reachflow` binary is linked this way: tests, benches and examples are not.
fn release_link_args() {
    println!("cargo:rerun-if-env-changed=REACHFLOW_KEEP_SYMBOLS");
    let release = std::env::var("PROFILE").as_deref() == Ok("release");
    let linux = std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux");
    let keep = std::env::var("REACHFLOW_KEEP_SYMBOLS").is_ok_and(|v| !v.is_empty() && v != "0");
    if release && linux && !keep {
        println!("cargo:rustc-link-arg-bins=-Wl,--compress-debug-sections=zlib");
        println!("cargo:rustc-link-arg-bins=-Wl,--discard-all");
    }
}

/// Every file under `root/dir`, as paths relative to `root`.
fn walk(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(root.join(dir)) else {
        return;
    };
    for entry in entries.flatten() {
        let rel = dir.join(entry.file_name());
        match entry.file_type() {
            Ok(t) if t.is_dir() => walk(root, &rel, out),
            Ok(t) if t.is_file() => out.push(rel),
            _ => {}
        }
    }
}

/// 64-bit FNV-1a.
struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
}
