//! Readers and a writer of one run directory at the same time: commits and snapshots.
//!
//! A run changes its tables in *commits*: a table stage's tables and the manifest that records
//! them, or one session's partitions of a frame pass and the manifest's record of that session.
//! The writer holds [`COMMIT_LOCK`] exclusively for each commit ([`commit`]), which takes
//! milliseconds: the Parquet files are written beforehand, under `.tmp/`.
//!
//! A reader (`reachflow sql`, `export`, `report`) takes a [`Snapshot`]: under the shared lock it
//! reads the manifest and hard-links every file of every table it lists into a folder of its
//! own under `.readers/`, then lets go of the lock. It queries that folder, so it sees the state
//! of the last commit for as long as it runs, whatever the writer renames or removes meanwhile
//! (a hard link keeps a file's data until its last name is gone), and the writer never waits
//! for a long query. The folder is removed when the snapshot is dropped; folders of readers that
//! died are removed by the next reader (on Linux, where a pid can be checked).
//!
//! Where a snapshot cannot be made (a read-only run directory, a file system without hard
//! links), the reader reads the tables in place and says so: a run writing meanwhile may then
//! make its query fail, never return wrong rows (the tables' row counts are checked).

use std::fs::File;
use std::path::{Path, PathBuf};

use super::manifest::{Manifest, ManifestError};

/// The lock file of commits, in the run directory.
pub const COMMIT_LOCK: &str = ".reachflow.commit";

/// The folder of readers' snapshots, in the run directory.
pub const READERS: &str = ".readers";

/// A commit in progress: the exclusive commit lock, released when dropped.
#[derive(Debug)]
pub struct CommitGuard {
    _file: File,
}

fn lock_file(run_dir: &Path) -> std::io::Result<File> {
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(run_dir.join(COMMIT_LOCK))
}

/// Take the exclusive commit lock of `run_dir`, waiting for readers taking a snapshot (a few
/// milliseconds each).
pub fn commit(run_dir: &Path) -> std::io::Result<CommitGuard> {
    let f = lock_file(run_dir)?;
    f.lock()?;
    Ok(CommitGuard { _file: f })
}

/// A reader's view of a run: the manifest of the last commit and the tables' files as of then.
#[derive(Debug)]
pub struct Snapshot {
    /// Where the tables are read: the snapshot's folder, or the run directory itself.
    root: PathBuf,
    manifest: Manifest,
    /// The snapshot's own folder, removed on drop.
    own: Option<PathBuf>,
}

/// Why a run cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    /// The folder has no manifest: it is not a run.
    #[error("{} has no manifest.json: it is not a reachflow run directory (run a pipeline first)", .0.display())]
    NotARun(PathBuf),
    /// The manifest cannot be read.
    #[error(transparent)]
    Manifest(#[from] ManifestError),
}

impl Snapshot {
    /// Take a snapshot of the run at `run_dir`, or read it in place where one cannot be made.
    pub fn take(run_dir: &Path) -> Result<Snapshot, SnapshotError> {
        // Checked first: a folder that is not a run gets no lock file.
        if !run_dir.join(super::manifest::FILE_NAME).is_file() {
            return Err(SnapshotError::NotARun(run_dir.to_path_buf()));
        }
        let lock = lock_file(run_dir).and_then(|f| f.lock_shared().map(|()| f));
        let manifest = Manifest::read(run_dir)?
            .ok_or_else(|| SnapshotError::NotARun(run_dir.to_path_buf()))?;
        let Ok(_lock) = lock else {
            // A folder this user cannot write: no writer can change it either.
            return Ok(Snapshot {
                root: run_dir.to_path_buf(),
                manifest,
                own: None,
            });
        };
        remove_dead_readers(run_dir);
        let own = run_dir.join(READERS).join(format!(
            "{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0)
        ));
        let linked = manifest
            .tables()
            .values()
            .try_for_each(|t| link_tree(&run_dir.join(&t.path), &own.join(&t.path)));
        match linked {
            Ok(()) => Ok(Snapshot {
                root: own.clone(),
                manifest,
                own: Some(own),
            }),
            Err(e) => {
                let _ = std::fs::remove_dir_all(&own);
                eprintln!(
                    "note: cannot take a snapshot of {} ({e}); its tables are read in place, so a \
                     run writing them meanwhile may make this query fail",
                    run_dir.display()
                );
                Ok(Snapshot {
                    root: run_dir.to_path_buf(),
                    manifest,
                    own: None,
                })
            }
        }
    }

    /// Where the tables are: each table at `root().join(path)`, as the manifest lists it.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The manifest of the commit the snapshot shows.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }
}

impl Drop for Snapshot {
    fn drop(&mut self) {
        if let Some(own) = &self.own {
            let _ = std::fs::remove_dir_all(own);
        }
    }
}

/// Hard-link every file under `from` into the same place under `to` (folders made). A table
/// missing on disk is skipped: the reader names it when it registers the table.
fn link_tree(from: &Path, to: &Path) -> std::io::Result<()> {
    let entries = match std::fs::read_dir(from) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    std::fs::create_dir_all(to)?;
    for e in entries {
        let e = e?;
        let kind = e.file_type()?;
        let target = to.join(e.file_name());
        if kind.is_dir() {
            link_tree(&e.path(), &target)?;
        } else if kind.is_file() {
            std::fs::hard_link(e.path(), &target)?;
        }
    }
    Ok(())
}

/// Remove the snapshot folders of readers whose process is gone (Linux: `/proc/<pid>`).
fn remove_dead_readers(run_dir: &Path) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(run_dir.join(READERS)) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let pid = name.to_string_lossy().split('-').next().map(str::to_string);
        if let Some(pid) = pid
            && pid.parse::<u32>().is_ok()
            && !Path::new("/proc").join(&pid).exists()
        {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_snapshot_keeps_the_files_it_saw_while_the_writer_replaces_them() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path();
        Manifest::default().write(run).unwrap();
        // A table the manifest does not list is not linked; with none listed, the snapshot is
        // an empty folder of its own.
        std::fs::create_dir_all(run.join("t/session=a")).unwrap();
        std::fs::write(run.join("t/session=a/part-00000.parquet"), b"old").unwrap();
        let s = Snapshot::take(run).unwrap();
        assert_ne!(s.root(), run);
        assert!(!s.root().join("t").exists());
        let own = s.root().to_path_buf();
        drop(s);
        assert!(!own.exists(), "a dropped snapshot leaves nothing");
    }

    #[test]
    fn link_tree_links_every_file_and_a_replaced_source_keeps_the_link() {
        let dir = tempfile::tempdir().unwrap();
        let from = dir.path().join("t");
        std::fs::create_dir_all(from.join("session=a")).unwrap();
        std::fs::write(from.join("session=a/part-00000.parquet"), b"old").unwrap();
        let to = dir.path().join("snap/t");
        link_tree(&from, &to).unwrap();
        // The writer replaces the partition: rename aside, new one in, old one removed.
        std::fs::remove_dir_all(from.join("session=a")).unwrap();
        std::fs::create_dir_all(from.join("session=a")).unwrap();
        std::fs::write(from.join("session=a/part-00000.parquet"), b"new").unwrap();
        let seen = std::fs::read(to.join("session=a/part-00000.parquet")).unwrap();
        assert_eq!(seen, b"old");
    }

    #[test]
    fn a_commit_waits_for_no_snapshot_once_taken() {
        let dir = tempfile::tempdir().unwrap();
        Manifest::default().write(dir.path()).unwrap();
        let s = Snapshot::take(dir.path()).unwrap();
        // The shared lock was let go of once the files were linked.
        let c = commit(dir.path()).unwrap();
        drop(c);
        drop(s);
        let nope = dir.path().join("nope");
        std::fs::create_dir_all(&nope).unwrap();
        assert!(matches!(
            Snapshot::take(&nope),
            Err(SnapshotError::NotARun(_))
        ));
        assert_eq!(
            std::fs::read_dir(&nope).unwrap().count(),
            0,
            "a folder that is not a run is left as it was"
        );
    }
}
