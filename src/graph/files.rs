//! Content digests of the files a graph reads (inputs, images, model
//! weights), remembered for the process by their metadata, as git's index
//! and build systems do: a file whose size, modification and change times,
//! inode and device are what they were when it was hashed is not read again.
//! A watch session hashes its model weights once instead of on every
//! rebuild.
//!
//! File times are coarse (the kernel's clock tick), so a file rewritten
//! within one tick of being hashed could keep its metadata ("racy git"): an
//! entry is trusted only when the file was last changed well before it was
//! hashed; otherwise the file is read and hashed again.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, SystemTime};

/// How long before its hashing a file must have last changed for the entry
/// to be trusted (many times any file system's timestamp granularity).
const SETTLED: Duration = Duration::from_millis(100);

#[derive(Clone, Copy, PartialEq, Eq)]
struct Meta {
    len: u64,
    modified: Option<SystemTime>,
    changed: (i64, i64),
    inode: (u64, u64),
}

fn meta(path: &Path) -> std::io::Result<Meta> {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata(path)?;
    Ok(Meta {
        len: m.len(),
        modified: m.modified().ok(),
        changed: (m.ctime(), m.ctime_nsec()),
        inode: (m.dev(), m.ino()),
    })
}

struct Entry {
    meta: Meta,
    digest: blake3::Hash,
    trusted: bool,
}

static MEMO: Mutex<Option<HashMap<PathBuf, Entry>>> = Mutex::new(None);

/// The blake3 digest of the file's bytes.
pub fn digest(path: &Path) -> std::io::Result<blake3::Hash> {
    let before = meta(path)?;
    if let Ok(memo) = MEMO.lock()
        && let Some(e) = memo.as_ref().and_then(|m| m.get(path))
        && e.trusted
        && e.meta == before
    {
        return Ok(e.digest);
    }
    let hashed_at = SystemTime::now();
    let digest = blake3::hash(&crate::io::read_file(path)?);
    // Trusted later only if nothing changed while it was read and it had
    // settled before.
    let after = meta(path)?;
    let settled = before
        .modified
        .is_some_and(|m| hashed_at.duration_since(m).is_ok_and(|age| age >= SETTLED));
    if let Ok(mut memo) = MEMO.lock() {
        memo.get_or_insert_with(HashMap::new).insert(
            path.to_path_buf(),
            Entry {
                meta: after,
                digest,
                trusted: settled && after == before,
            },
        );
    }
    Ok(digest)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rewritten_file_is_hashed_again() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f");
        std::fs::write(&p, b"one").unwrap();
        let a = digest(&p).unwrap();
        assert_eq!(a, blake3::hash(b"one"));
        // Rewritten at once with the same size: still seen.
        std::fs::write(&p, b"two").unwrap();
        assert_eq!(digest(&p).unwrap(), blake3::hash(b"two"));
        std::thread::sleep(SETTLED * 2);
        assert_eq!(digest(&p).unwrap(), blake3::hash(b"two"));
        std::fs::write(&p, b"six").unwrap();
        assert_eq!(digest(&p).unwrap(), blake3::hash(b"six"));
        std::fs::remove_file(&p).unwrap();
        assert!(digest(&p).is_err());
    }
}
