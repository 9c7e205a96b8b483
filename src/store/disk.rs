//! Free space on the disk that holds a path, and what a full disk means for a message.

use std::path::Path;

/// Bytes an unprivileged user may still write on the file system holding `path` (or its nearest
/// existing ancestor: the folder may not exist yet). `None` where it cannot be told (not a Unix
/// system, or the call failed).
pub fn available(path: &Path) -> Option<u64> {
    let mut p = std::path::absolute(path).ok()?;
    while !p.exists() {
        p = p.parent()?.to_path_buf();
    }
    available_at(&p)
}

#[cfg(unix)]
fn available_at(p: &Path) -> Option<u64> {
    let s = rustix::fs::statvfs(p).ok()?;
    Some(s.f_bavail.saturating_mul(s.f_frsize))
}

#[cfg(not(unix))]
fn available_at(_p: &Path) -> Option<u64> {
    None
}

/// What to add to the message of a failed write whose cause is `cause`: a hint when the disk is
/// full, else nothing.
pub fn full_disk_hint(cause: &str) -> &'static str {
    if cause.contains("No space left on device") || cause.contains("StorageFull") {
        "; the disk is full: free space on it, or give the pipeline a run_dir on a disk with room \
         (the tables written before are kept)"
    } else {
        ""
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_not_made_yet_has_the_space_of_its_nearest_ancestor() {
        let dir = tempfile::tempdir().unwrap();
        let here = available(dir.path());
        assert!(here.is_some_and(|b| b > 0), "{here:?}");
        let deeper = available(&dir.path().join("a/b/c"));
        assert!(deeper.is_some());
        assert!(full_disk_hint("No space left on device (os error 28)").contains("disk is full"));
        assert_eq!(full_disk_hint("permission denied"), "");
    }
}
