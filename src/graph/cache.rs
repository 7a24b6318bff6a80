//! The two-tier cache of node values, keyed by cache key.
//!
//! - Memory: recently used values, bounded in bytes (least recently used out).
//! - Disk: a content-addressed store under the cache directory: `ac/KEY`
//!   holds the key itself and the digest of the value computed for it (an
//!   entry moved or copied under another key's name is refused: it is bound
//!   to its key), `cas/DI/DIGEST` the value's canonical bytes. Every file is written to a temporary and
//!   renamed, so concurrent builds sharing a directory never see half an
//!   entry; a value read back is checked against its digest, and a corrupt or
//!   truncated entry is deleted and reported as a miss, never trusted.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use super::node::EngineValue;
use crate::digest::{Digest, hex};

/// Default bound of the memory tier.
pub const DEFAULT_MEMORY_BYTES: usize = 2 << 30;

struct MemEntry<V> {
    value: Arc<V>,
    digest: Digest,
    bytes: usize,
    tick: u64,
}

struct Mem<V> {
    map: HashMap<Digest, MemEntry<V>>,
    bytes: usize,
    tick: u64,
}

impl<V> Default for Mem<V> {
    fn default() -> Self {
        Mem {
            map: HashMap::new(),
            bytes: 0,
            tick: 0,
        }
    }
}

/// Result of a lookup.
pub enum Lookup<V> {
    Hit(Arc<V>, Digest),
    /// No entry, or an entry that failed verification (then `corrupt`).
    Miss {
        corrupt: bool,
    },
}

/// The cache of one engine's values.
pub struct Cache<V> {
    dir: Option<PathBuf>,
    mem: Mutex<Mem<V>>,
    limit: usize,
}

static TMP: AtomicU64 = AtomicU64::new(0);

fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join(format!(
        ".{}{}.{}",
        crate::io::TEMP_MARK,
        std::process::id(),
        TMP.fetch_add(1, Ordering::Relaxed)
    ));
    // A temporary left by a failed write (a full disk) is removed, so it
    // does not hold the space that later builds need.
    std::fs::write(&tmp, bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .inspect_err(|_| {
            let _ = std::fs::remove_file(&tmp);
        })
}

impl<V: EngineValue> Cache<V> {
    /// A cache with a disk tier in `dir` (none when `None`) and a memory tier
    /// of at most `memory_bytes`.
    pub fn new(dir: Option<PathBuf>, memory_bytes: usize) -> Cache<V> {
        // Temporaries of writes that a kill interrupted, swept at most once
        // an hour (the sweep lists every entry; a failed write removes its
        // own temporary at once).
        if let Some(d) = &dir {
            let marker = d.join(".swept");
            let due = std::fs::metadata(&marker)
                .and_then(|m| m.modified())
                .ok()
                .and_then(|t| t.elapsed().ok())
                .is_none_or(|age| age >= std::time::Duration::from_secs(3600));
            if due {
                crate::io::remove_stale_temps(&d.join("ac"));
                if let Ok(entries) = std::fs::read_dir(d.join("cas")) {
                    for e in entries.flatten() {
                        crate::io::remove_stale_temps(&e.path());
                    }
                }
                let _ = std::fs::write(&marker, b"");
            }
        }
        Cache {
            dir,
            mem: Mutex::new(Mem::default()),
            limit: memory_bytes,
        }
    }

    pub fn dir(&self) -> Option<&Path> {
        self.dir.as_deref()
    }

    fn ac_path(&self, key: &Digest) -> Option<PathBuf> {
        self.dir.as_ref().map(|d| d.join("ac").join(hex(key)))
    }

    fn cas_path(&self, digest: &Digest) -> Option<PathBuf> {
        let h = hex(digest);
        self.dir
            .as_ref()
            .map(|d| d.join("cas").join(&h[..2]).join(h))
    }

    /// Looks a cache key up, memory first, then disk.
    pub fn get(&self, key: &Digest) -> Lookup<V> {
        if let Ok(mut m) = self.mem.lock() {
            m.tick += 1;
            let tick = m.tick;
            if let Some(e) = m.map.get_mut(key) {
                e.tick = tick;
                return Lookup::Hit(e.value.clone(), e.digest);
            }
        }
        let Some(ac) = self.ac_path(key) else {
            return Lookup::Miss { corrupt: false };
        };
        let Ok(text) = std::fs::read_to_string(&ac) else {
            return Lookup::Miss { corrupt: false };
        };
        // "KEY DIGEST"; anything else (another key's entry, an entry of an
        // older format, garbage) is dropped.
        let digest = match text.trim().split_once(' ') {
            Some((k, d)) if parse_hex(k) == Some(*key) => parse_hex(d),
            _ => None,
        };
        let Some(digest) = digest else {
            let _ = std::fs::remove_file(&ac);
            return Lookup::Miss { corrupt: true };
        };
        let Some(cas) = self.cas_path(&digest) else {
            return Lookup::Miss { corrupt: false };
        };
        let Ok(bytes) = std::fs::read(&cas) else {
            return Lookup::Miss { corrupt: true };
        };
        if *blake3::hash(&bytes).as_bytes() != digest {
            let _ = std::fs::remove_file(&cas);
            return Lookup::Miss { corrupt: true };
        }
        match V::from_bytes(&bytes) {
            Ok(v) => {
                let v = Arc::new(v);
                self.put_mem(*key, v.clone(), digest);
                Lookup::Hit(v, digest)
            }
            Err(_) => {
                let _ = std::fs::remove_file(&cas);
                Lookup::Miss { corrupt: true }
            }
        }
    }

    fn put_mem(&self, key: Digest, value: Arc<V>, digest: Digest) {
        let bytes = value.size_bytes();
        if bytes > self.limit {
            return;
        }
        let Ok(mut m) = self.mem.lock() else { return };
        m.tick += 1;
        let tick = m.tick;
        if let Some(old) = m.map.insert(
            key,
            MemEntry {
                value,
                digest,
                bytes,
                tick,
            },
        ) {
            m.bytes -= old.bytes;
        }
        m.bytes += bytes;
        while m.bytes > self.limit {
            let Some((&k, _)) = m.map.iter().min_by_key(|(_, e)| e.tick) else {
                break;
            };
            if let Some(e) = m.map.remove(&k) {
                m.bytes -= e.bytes;
            }
        }
    }

    /// Stores a computed value under its cache key in both tiers; returns its digest.
    pub fn put(&self, key: &Digest, value: Arc<V>) -> std::io::Result<Digest> {
        let bytes = value.to_bytes();
        let digest = *blake3::hash(&bytes).as_bytes();
        if let (Some(cas), Some(ac)) = (self.cas_path(&digest), self.ac_path(key)) {
            if !cas.exists() {
                write_atomic(&cas, &bytes)?;
            }
            write_atomic(&ac, format!("{} {}", hex(key), hex(&digest)).as_bytes())?;
        }
        self.put_mem(*key, value, digest);
        Ok(digest)
    }

    /// Keeps a value in the memory tier only (when the disk tier cannot be
    /// written); returns its digest.
    pub fn put_memory_only(&self, key: &Digest, value: Arc<V>) -> Digest {
        let digest = *blake3::hash(&value.to_bytes()).as_bytes();
        self.put_mem(*key, value, digest);
        digest
    }

    /// Bytes held by the memory tier.
    pub fn memory_bytes(&self) -> usize {
        self.mem.lock().map(|m| m.bytes).unwrap_or(0)
    }

    /// Writes an auxiliary record (e.g. the explain records) atomically.
    pub fn write_record(&self, name: &str, bytes: &[u8]) -> std::io::Result<()> {
        match &self.dir {
            Some(d) => write_atomic(&d.join("records").join(name), bytes),
            None => Ok(()),
        }
    }

    pub fn read_record(&self, name: &str) -> Option<Vec<u8>> {
        std::fs::read(self.dir.as_ref()?.join("records").join(name)).ok()
    }

    /// The auxiliary records whose names start with `prefix`, in name order.
    pub fn records(&self, prefix: &str) -> Vec<Vec<u8>> {
        let Some(dir) = &self.dir else {
            return Vec::new();
        };
        let mut names: Vec<String> = std::fs::read_dir(dir.join("records"))
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|n| n.starts_with(prefix) && n.ends_with(".json"))
            .collect();
        names.sort();
        names.iter().filter_map(|n| self.read_record(n)).collect()
    }
}

fn parse_hex(s: &str) -> Option<Digest> {
    if s.len() != 64 {
        return None;
    }
    let mut d = [0u8; 32];
    for (i, byte) in d.iter_mut().enumerate() {
        *byte = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(d)
}

#[cfg(test)]
mod tests {
    use super::super::toy::Val;
    use super::*;

    #[test]
    fn an_entry_under_another_keys_name_is_a_miss() {
        let dir = tempfile::tempdir().unwrap();
        let value = |n: usize| Arc::new(Val::Nums(vec![1.0; n]));
        let (k1, k2) = ([1u8; 32], [2u8; 32]);
        {
            let c = Cache::new(Some(dir.path().to_path_buf()), 0);
            c.put(&k1, value(4)).unwrap();
            c.put(&k2, value(8)).unwrap();
        }
        // Swap the two action-cache entries on disk.
        let ac = dir.path().join("ac");
        let (p1, p2) = (ac.join(hex(&k1)), ac.join(hex(&k2)));
        let (b1, b2) = (std::fs::read(&p1).unwrap(), std::fs::read(&p2).unwrap());
        std::fs::write(&p1, b2).unwrap();
        std::fs::write(&p2, b1).unwrap();
        let c = Cache::<Val>::new(Some(dir.path().to_path_buf()), 0);
        assert!(matches!(c.get(&k1), Lookup::Miss { corrupt: true }));
        assert!(matches!(c.get(&k2), Lookup::Miss { corrupt: true }));
        // Written again, they are found.
        c.put(&k1, value(4)).unwrap();
        assert!(matches!(c.get(&k1), Lookup::Hit(..)));
    }
}
