//! The cache of node values, keyed by cache key, in up to three tiers.
//!
//! - Memory: recently used values, bounded in bytes (least recently used out).
//! - Local: a content-addressed store in the cache directory
//!   ([`DirStore`]): `ac/KEY` holds the key itself and the digest of the
//!   value computed for it (an entry moved or copied under another key's
//!   name is refused: it is bound to its key), `cas/DI/DIGEST` the value's
//!   canonical bytes.
//! - Remote (optional): the same objects in a store the shards of a build
//!   share ([`RemoteStore`]: S3 or a shared file system), written once
//!   (put-if-absent) and read through the local tier, which keeps a copy
//!   of each object read.
//!
//! Objects are written whole (a temporary renamed or linked into place, one
//! request on S3), values before the entries that name them, so concurrent
//! builds never see half an entry. A value read back from any tier is
//! checked against its digest; a corrupt or truncated object is deleted
//! from its tier and reported as a miss, never trusted.
//!
//! [`RemoteStore`]: crate::io::store::RemoteStore

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use super::node::EngineValue;
use crate::digest::{Digest, hex};
use crate::io::store::{DirStore, Store, Traffic};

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

/// Result of [`Cache::entry`].
pub enum Entry<V> {
    /// The value's digest, and the value when the memory tier has it.
    Found(Digest, Option<Arc<V>>),
    Missing {
        corrupt: bool,
    },
}

/// What one store tier holds for a key.
enum Tier<V> {
    /// The value, its digest, its entry and its bytes (to copy them into
    /// the local tier).
    Hit(V, Digest, String, Vec<u8>),
    Miss,
    Corrupt,
}

/// The cache of one engine's values.
pub struct Cache<V> {
    local: Option<Arc<DirStore>>,
    remote: Option<Box<dyn Store>>,
    mem: Mutex<Mem<V>>,
    limit: usize,
}

fn ac_name(key: &Digest) -> String {
    format!("ac/{}", hex(key))
}

fn cas_name(digest: &Digest) -> String {
    let h = hex(digest);
    format!("cas/{}/{h}", &h[..2])
}

fn record_name(name: &str) -> String {
    format!("records/{name}")
}

impl<V: EngineValue> Cache<V> {
    /// A cache with a local tier in `dir` (none when `None`) and a memory
    /// tier of at most `memory_bytes`.
    pub fn new(dir: Option<PathBuf>, memory_bytes: usize) -> Cache<V> {
        Cache {
            local: dir.map(|d| Arc::new(DirStore::open(d))),
            remote: None,
            mem: Mutex::new(Mem::default()),
            limit: memory_bytes,
        }
    }

    /// A cache whose values are shared through `remote`, read through the
    /// local tier in `dir` (none when `None`).
    pub fn with_remote(
        dir: Option<PathBuf>,
        remote: Box<dyn Store>,
        memory_bytes: usize,
    ) -> Cache<V> {
        Cache {
            remote: Some(remote),
            ..Cache::new(dir, memory_bytes)
        }
    }

    /// The local tier's directory.
    pub fn dir(&self) -> Option<&Path> {
        self.local.as_deref().map(DirStore::root)
    }

    /// What has moved to and from the remote tier (none without one).
    pub fn traffic(&self) -> Option<Traffic> {
        self.remote.as_ref().map(|r| r.traffic())
    }

    /// What `store` holds for `key`, verified; a bad object is removed.
    fn read_tier(store: &dyn Store, key: &Digest) -> Tier<V> {
        // A store that cannot be read is a miss: the value is computed.
        let Ok(Some(text)) = store.get(&ac_name(key)) else {
            return Tier::Miss;
        };
        let Some((digest, text)) = Self::read_entry(store, key, &text) else {
            return Tier::Corrupt;
        };
        Self::read_value(store, key, digest, text, store.get(&cas_name(&digest)))
    }

    /// The digest an entry of `key` (its bytes `text`, read from `store`)
    /// names, and the entry; `None` for a bad one, then removed.
    fn read_entry(store: &dyn Store, key: &Digest, text: &[u8]) -> Option<(Digest, String)> {
        let text = String::from_utf8_lossy(text).trim().to_string();
        match entry_digest(key, &text) {
            Some(digest) => Some((digest, text)),
            None => {
                let _ = store.remove(&ac_name(key));
                None
            }
        }
    }

    /// The value `digest` of `key`'s entry `text` from what reading it
    /// from `store` gave, verified; a bad object is removed.
    fn read_value(
        store: &dyn Store,
        key: &Digest,
        digest: Digest,
        text: String,
        read: crate::error::Result<Option<Vec<u8>>>,
    ) -> Tier<V> {
        let cas = cas_name(&digest);
        let bytes = match read {
            Ok(Some(b)) => b,
            // An entry whose value is gone is dropped too, so that a value
            // computed again can be entered (entries are written once).
            Ok(None) => {
                let _ = store.remove(&ac_name(key));
                return Tier::Corrupt;
            }
            Err(_) => return Tier::Miss,
        };
        if *blake3::hash(&bytes).as_bytes() != digest {
            let _ = store.remove(&cas);
            return Tier::Corrupt;
        }
        match V::from_bytes(&bytes) {
            Ok(v) => Tier::Hit(v, digest, text, bytes),
            Err(_) => {
                let _ = store.remove(&cas);
                Tier::Corrupt
            }
        }
    }

    /// The digest of the value stored under `key`, from its entry, with no
    /// value read (unless the memory tier has it): memory, then the local
    /// tier, then the remote one; an entry counts where its value's object
    /// exists. The value itself is checked when it is read ([`Cache::get`]).
    pub fn entry(&self, key: &Digest) -> Entry<V> {
        if let Ok(m) = self.mem.lock()
            && let Some(e) = m.map.get(key)
        {
            return Entry::Found(e.digest, Some(e.value.clone()));
        }
        let mut corrupt = false;
        let tiers = self
            .local
            .iter()
            .map(|l| l.as_ref() as &dyn Store)
            .chain(self.remote.as_deref());
        for store in tiers {
            match Self::entry_in(store, key) {
                Some(Some(d)) => return Entry::Found(d, None),
                Some(None) => corrupt = true,
                None => {}
            }
        }
        Entry::Missing { corrupt }
    }

    /// Whether each key has an entry whose value exists ([`Cache::entry`]
    /// of each), with the remote tier asked for all the keys the nearer
    /// tiers lack at once: two waits in all, not two per key.
    pub fn entries(&self, keys: &[Digest]) -> Vec<bool> {
        let mut found: Vec<bool> = keys
            .iter()
            .map(|k| {
                if let Ok(m) = self.mem.lock()
                    && m.map.contains_key(k)
                {
                    return true;
                }
                self.local
                    .as_deref()
                    .is_some_and(|l| matches!(Self::entry_in(l, k), Some(Some(_))))
            })
            .collect();
        let Some(remote) = self.remote.as_deref() else {
            return found;
        };
        let missing: Vec<usize> = (0..keys.len()).filter(|&i| !found[i]).collect();
        let names: Vec<String> = missing.iter().map(|&i| ac_name(&keys[i])).collect();
        // The values the entries name.
        let mut named = Vec::new();
        for (&i, text) in missing.iter().zip(remote.get_many(&names)) {
            let Ok(Some(text)) = text else { continue };
            if let Some((d, _)) = Self::read_entry(remote, &keys[i], &text) {
                named.push((i, cas_name(&d)));
            }
        }
        let cas: Vec<String> = named.iter().map(|(_, c)| c.clone()).collect();
        for ((i, _), exists) in named.iter().zip(remote.exists_many(&cas)) {
            match exists {
                Ok(true) => found[*i] = true,
                // An entry whose value is gone, dropped as `entry` does.
                Ok(false) => {
                    let _ = remote.remove(&ac_name(&keys[*i]));
                }
                Err(_) => {}
            }
        }
        found
    }

    /// The digest that `store`'s entry of `key` names, where that value
    /// exists (`None`: no entry; `Some(None)`: a bad one, removed).
    fn entry_in(store: &dyn Store, key: &Digest) -> Option<Option<Digest>> {
        let ac = ac_name(key);
        let Ok(Some(text)) = store.get(&ac) else {
            return None;
        };
        match entry_digest(key, &String::from_utf8_lossy(&text)) {
            Some(d) if store.exists(&cas_name(&d)).unwrap_or(false) => Some(Some(d)),
            // An entry of another key or format, or whose value is gone.
            _ => {
                let _ = store.remove(&ac);
                Some(None)
            }
        }
    }

    /// Looks a cache key up: memory, then the local tier, then the remote
    /// one (whose objects are then copied into the local tier).
    pub fn get(&self, key: &Digest) -> Lookup<V> {
        let mut corrupt = match self.get_near(key) {
            Lookup::Miss { corrupt } => corrupt,
            hit => return hit,
        };
        if let Some(remote) = &self.remote {
            match Self::read_tier(remote.as_ref(), key) {
                Tier::Hit(v, digest, entry, bytes) => {
                    return self.keep_remote(key, v, digest, &entry, &bytes);
                }
                Tier::Corrupt => corrupt = true,
                Tier::Miss => {}
            }
        }
        Lookup::Miss { corrupt }
    }

    /// [`Cache::get`] in the memory and local tiers only.
    fn get_near(&self, key: &Digest) -> Lookup<V> {
        if let Some(hit) = self.mem_get(key) {
            return hit;
        }
        let Some(local) = &self.local else {
            return Lookup::Miss { corrupt: false };
        };
        match Self::read_tier(local.as_ref(), key) {
            Tier::Hit(v, digest, _, _) => {
                let v = Arc::new(v);
                self.put_mem(*key, v.clone(), digest);
                Lookup::Hit(v, digest)
            }
            Tier::Corrupt => Lookup::Miss { corrupt: true },
            Tier::Miss => Lookup::Miss { corrupt: false },
        }
    }

    /// A value read from the remote tier, copied into the local and memory
    /// tiers.
    fn keep_remote(
        &self,
        key: &Digest,
        v: V,
        digest: Digest,
        entry: &str,
        bytes: &[u8],
    ) -> Lookup<V> {
        if let Some(local) = &self.local {
            let _ = local
                .put_new(&cas_name(&digest), bytes)
                .and_then(|_| local.put(&ac_name(key), entry.as_bytes()));
        }
        let v = Arc::new(v);
        self.put_mem(*key, v.clone(), digest);
        Lookup::Hit(v, digest)
    }

    /// [`Cache::get`] of each key, with the remote tier asked for all the
    /// keys the nearer tiers lack at once: their entries in one batch of
    /// concurrent requests, then their values in another.
    pub fn get_many(&self, keys: &[Digest]) -> Vec<Lookup<V>> {
        let Some(remote) = self.remote.as_deref() else {
            return keys.iter().map(|k| self.get(k)).collect();
        };
        let mut out: Vec<Lookup<V>> = keys.iter().map(|k| self.get_near(k)).collect();
        let missing: Vec<usize> = (0..keys.len())
            .filter(|&i| matches!(out[i], Lookup::Miss { .. }))
            .collect();
        let names: Vec<String> = missing.iter().map(|&i| ac_name(&keys[i])).collect();
        let mut named = Vec::new();
        for (&i, text) in missing.iter().zip(remote.get_many(&names)) {
            let Ok(Some(text)) = text else { continue };
            match Self::read_entry(remote, &keys[i], &text) {
                Some((digest, entry)) => named.push((i, digest, entry)),
                None => out[i] = Lookup::Miss { corrupt: true },
            }
        }
        let cas: Vec<String> = named.iter().map(|(_, d, _)| cas_name(d)).collect();
        for ((i, digest, entry), read) in named.into_iter().zip(remote.get_many(&cas)) {
            out[i] = match Self::read_value(remote, &keys[i], digest, entry, read) {
                Tier::Hit(v, digest, entry, bytes) => {
                    self.keep_remote(&keys[i], v, digest, &entry, &bytes)
                }
                Tier::Corrupt => Lookup::Miss { corrupt: true },
                Tier::Miss => Lookup::Miss { corrupt: false },
            };
        }
        out
    }

    /// The memory tier's value of `key`, marked as just used.
    fn mem_get(&self, key: &Digest) -> Option<Lookup<V>> {
        let mut m = self.mem.lock().ok()?;
        m.tick += 1;
        let tick = m.tick;
        let e = m.map.get_mut(key)?;
        e.tick = tick;
        Some(Lookup::Hit(e.value.clone(), e.digest))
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

    /// Stores a computed value under its cache key in every tier; returns
    /// its digest. In the remote tier the value and the entry are written only
    /// where none of that name is (a racing writer's equal one stands).
    pub fn put(&self, key: &Digest, value: Arc<V>) -> crate::error::Result<Digest> {
        self.store(key, value, false)
    }

    /// [`Cache::put`], with the remote tier written in the background (the
    /// caller goes on while it uploads; [`Cache::flush`] waits): for the
    /// many small values, such as patches, whose writes a build need not
    /// wait for. A failed write is counted in the traffic, not returned.
    pub fn put_later(&self, key: &Digest, value: Arc<V>) -> crate::error::Result<Digest> {
        self.store(key, value, true)
    }

    fn store(&self, key: &Digest, value: Arc<V>, later: bool) -> crate::error::Result<Digest> {
        let bytes = value.to_bytes();
        let digest = *blake3::hash(&bytes).as_bytes();
        let (ac, cas) = (ac_name(key), cas_name(&digest));
        let entry = format!("{} {}", hex(key), hex(&digest));
        self.put_mem(*key, value, digest);
        let Some(remote) = &self.remote else {
            if let Some(l) = &self.local {
                put_local(l, &cas, &bytes, &ac, &entry)?;
            }
            return Ok(digest);
        };
        // With a remote tier the local one is a copy of it: an object is
        // written locally only once the remote store has it. Otherwise a
        // process killed mid-upload would leave local entries that hide the
        // missing uploads from its own re-run, and other machines would
        // compute those values again.
        //
        // A conditional write, with no look-up first: most values are new
        // (each patch is made once), and a racing writer's equal value is
        // refused by the store. The value before its entry, so that no
        // entry names a missing value.
        if later {
            let objects = vec![
                (cas.clone(), bytes.clone()),
                (ac.clone(), entry.clone().into_bytes()),
            ];
            let local = self.local.clone();
            remote.put_new_later(
                objects,
                Box::new(move || {
                    // A local copy that cannot be written is read from the
                    // remote tier again when it is needed.
                    if let Some(l) = local {
                        let _ = put_local(&l, &cas, &bytes, &ac, &entry);
                    }
                }),
            )?;
        } else {
            remote.put_new(&cas, &bytes)?;
            remote.put_new(&ac, entry.as_bytes())?;
            if let Some(l) = &self.local {
                put_local(l, &cas, &bytes, &ac, &entry)?;
            }
        }
        Ok(digest)
    }

    /// Waits for the remote tier's background writes ([`Cache::put_later`]).
    pub fn flush(&self) {
        if let Some(r) = &self.remote {
            r.flush();
        }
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

    /// The tier that holds the auxiliary records: the remote one, which
    /// every shard reads, when there is one.
    fn records_tier(&self) -> Option<&dyn Store> {
        match &self.remote {
            Some(r) => Some(r.as_ref()),
            None => self.local.as_deref().map(|l| l as &dyn Store),
        }
    }

    /// Writes an auxiliary record (the explain records, a shard's
    /// progress), replacing the one of that name.
    pub fn write_record(&self, name: &str, bytes: &[u8]) -> crate::error::Result<()> {
        match self.records_tier() {
            Some(s) => s.put(&record_name(name), bytes),
            None => Ok(()),
        }
    }

    pub fn read_record(&self, name: &str) -> Option<Vec<u8>> {
        self.records_tier()?.get(&record_name(name)).ok().flatten()
    }

    /// The auxiliary records whose names start with `prefix`, in name order.
    pub fn records(&self, prefix: &str) -> Vec<Vec<u8>> {
        let Some(s) = self.records_tier() else {
            return Vec::new();
        };
        s.list("records", prefix)
            .unwrap_or_default()
            .iter()
            .filter(|n| n.ends_with(".json"))
            .filter_map(|n| self.read_record(n))
            .collect()
    }
}

/// Writes a value (`cas`, `bytes`) and its entry (`ac`, `entry`) in the
/// local tier `l`, the value first.
fn put_local(
    l: &DirStore,
    cas: &str,
    bytes: &[u8],
    ac: &str,
    entry: &str,
) -> crate::error::Result<()> {
    l.put_new(cas, bytes)?;
    l.put(ac, entry.as_bytes())
}

/// The digest an entry (`"KEY DIGEST"`) names, if it is `key`'s; anything
/// else (another key's entry, an entry of an older format, garbage) is none.
fn entry_digest(key: &Digest, text: &str) -> Option<Digest> {
    match text.trim().split_once(' ') {
        Some((k, d)) if parse_hex(k) == Some(*key) => parse_hex(d),
        _ => None,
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

    /// A `file://` remote store in `dir/remote`: its directory, and a way
    /// to open it (once per machine a test plays).
    fn remote_in(dir: &Path) -> (PathBuf, impl Fn() -> Box<crate::io::store::RemoteStore>) {
        let remote_dir = dir.join("remote");
        let url = url::Url::from_directory_path(&remote_dir).unwrap();
        let open = move || Box::new(crate::io::store::RemoteStore::open(url.as_str()).unwrap());
        (remote_dir, open)
    }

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

    #[test]
    fn a_remote_tier_shares_values_is_read_through_and_drops_corrupt_objects() {
        let dir = tempfile::tempdir().unwrap();
        let (remote_dir, remote) = remote_in(dir.path());
        let value = Arc::new(Val::Nums(vec![2.0; 16]));
        let key = [7u8; 32];
        let a = Cache::with_remote(Some(dir.path().join("a")), remote(), 0);
        let digest = a.put(&key, value.clone()).unwrap();
        // A second machine: its own local tier, the same remote.
        let b = Cache::<Val>::with_remote(Some(dir.path().join("b")), remote(), 0);
        assert!(matches!(b.get(&key), Lookup::Hit(_, d) if d == digest));
        let t = b.traffic().unwrap();
        assert_eq!((t.objects_read, t.objects_written), (2, 0));
        // Read through: the second lookup is local, no request.
        assert!(dir.path().join("b").join(ac_name(&key)).is_file());
        assert!(matches!(b.get(&key), Lookup::Hit(..)));
        assert_eq!(b.traffic().unwrap().requests, t.requests);
        // A corrupted remote object is found out, removed, and written
        // again by the next put.
        let object = remote_dir.join(cas_name(&digest));
        let mut bytes = std::fs::read(&object).unwrap();
        bytes[3] ^= 1;
        std::fs::write(&object, bytes).unwrap();
        let c = Cache::<Val>::with_remote(Some(dir.path().join("c")), remote(), 0);
        assert!(matches!(c.get(&key), Lookup::Miss { corrupt: true }));
        assert!(!object.exists());
        c.put(&key, value).unwrap();
        let d = Cache::<Val>::with_remote(None, remote(), 0);
        assert!(matches!(d.get(&key), Lookup::Hit(_, x) if x == digest));
        // Records live in the remote tier, for every shard to read.
        a.write_record("progress-1.json", b"{}").unwrap();
        assert_eq!(d.records("progress-"), vec![b"{}".to_vec()]);
    }

    #[test]
    fn entries_and_values_looked_up_at_once_agree_with_one_by_one() {
        let dir = tempfile::tempdir().unwrap();
        let (remote_dir, remote) = remote_in(dir.path());
        let value = |x: f64| Arc::new(Val::Nums(vec![x; 16]));
        let keys: Vec<Digest> = (0..6u8).map(|i| [i; 32]).collect();
        // Another machine stored keys 0 to 3; key 3's value is then lost.
        let other = Cache::with_remote(Some(dir.path().join("other")), remote(), 0);
        let mut lost: Digest = [0; 32];
        for (i, k) in keys[..4].iter().enumerate() {
            lost = other.put(k, value(i as f64)).unwrap();
        }
        std::fs::remove_file(remote_dir.join(cas_name(&lost))).unwrap();
        // This one has key 4 itself, in its local tier (and so remotely).
        let c = Cache::with_remote(Some(dir.path().join("this")), remote(), 0);
        c.put(&keys[4], value(4.0)).unwrap();
        let before = c.traffic().unwrap().requests;
        let found = c.entries(&keys);
        assert_eq!(found, vec![true, true, true, false, true, false]);
        // Key 4 came from the local tier: 5 entries asked for remotely, then
        // the 4 values those found name, and the entry whose value is lost
        // removed.
        assert_eq!(c.traffic().unwrap().requests - before, 5 + 4 + 1);
        // The entry naming the lost value was dropped, as `entry` drops it.
        assert!(!remote_dir.join(ac_name(&keys[3])).exists());
        let fresh = Cache::<Val>::with_remote(None, remote(), 0);
        for (k, f) in keys.iter().zip(&found) {
            assert_eq!(matches!(fresh.entry(k), Entry::Found(..)), *f);
        }
        // Values read at once: key 2's value corrupted remotely is found
        // out and removed; the others are checked and kept locally.
        let Lookup::Hit(_, d2) = fresh.get(&keys[2]) else {
            panic!("key 2 is there")
        };
        let object = remote_dir.join(cas_name(&d2));
        let mut bytes = std::fs::read(&object).unwrap();
        bytes[5] ^= 1;
        std::fs::write(&object, bytes).unwrap();
        let d = Cache::<Val>::with_remote(Some(dir.path().join("d")), remote(), 0);
        let before = d.traffic().unwrap().requests;
        let got = d.get_many(&keys);
        // 6 entries, then the 4 values those found name (and the bad one
        // removed).
        assert_eq!(d.traffic().unwrap().requests - before, 6 + 4 + 1);
        for (i, g) in got.iter().enumerate() {
            match (i, g) {
                (0 | 1 | 4, Lookup::Hit(v, _)) => {
                    assert_eq!(**v, *value(i as f64));
                    assert!(dir.path().join("d").join(ac_name(&keys[i])).is_file());
                }
                (2, Lookup::Miss { corrupt: true }) | (3 | 5, Lookup::Miss { corrupt: false }) => {}
                (i, Lookup::Hit(..)) => panic!("key {i} found"),
                (i, Lookup::Miss { corrupt }) => panic!("key {i} missed, corrupt: {corrupt}"),
            }
        }
        assert!(!object.exists());
    }

    #[test]
    fn the_local_tier_holds_only_what_the_remote_one_has() {
        let dir = tempfile::tempdir().unwrap();
        let (remote_dir, remote) = remote_in(dir.path());
        let value = Arc::new(Val::Nums(vec![3.0; 16]));
        let local = dir.path().join("local");
        let (k1, k2, k3) = ([1u8; 32], [2u8; 32], [3u8; 32]);
        // The remote refuses writes: `cas` is a file, not a folder.
        std::fs::create_dir_all(&remote_dir).unwrap();
        std::fs::write(remote_dir.join("cas"), b"in the way").unwrap();
        let c = Cache::with_remote(Some(local.clone()), remote(), 1 << 20);
        assert!(c.put(&k1, value.clone()).is_err());
        c.put_later(&k2, value.clone()).unwrap();
        c.flush();
        assert!(c.traffic().unwrap().writes_failed >= 1);
        // Neither is in the local tier, so a re-run (a new process on the
        // same local tier) makes them again and uploads them.
        assert!(!local.join(ac_name(&k1)).exists());
        assert!(!local.join(ac_name(&k2)).exists());
        let again = Cache::<Val>::with_remote(Some(local.clone()), remote(), 0);
        assert!(matches!(again.get(&k2), Lookup::Miss { .. }));
        // Once the remote has a background write, so has the local tier.
        std::fs::remove_file(remote_dir.join("cas")).unwrap();
        again.put_later(&k3, value).unwrap();
        again.flush();
        assert!(local.join(ac_name(&k3)).is_file());
        assert!(remote_dir.join(ac_name(&k3)).is_file());
    }
}
