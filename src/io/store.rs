//! The object stores that hold the cache: a local directory
//! ([`DirStore`]) and a remote store ([`RemoteStore`]: S3 or a shared file
//! system, through the `object_store` crate) that the shards of a build
//! share.
//!
//! A store maps names (`ac/KEY`, `cas/DI/DIGEST`, `records/NAME`) to bytes.
//! It knows nothing of what they hold: the cache above it verifies every
//! value it reads against its digest. Objects are written whole or not at
//! all; [`Store::put_new`] writes an object only where none is (a temporary
//! hard-linked into place here, `If-None-Match: *` on S3), so two writers
//! racing on one name leave one object.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use futures_util::StreamExt;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStore, ObjectStoreExt, PutMode, PutOptions, PutPayload};
use serde::Serialize;

use crate::error::{Error, Result, excerpt};

/// What [`Store::put_new`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Put {
    Written,
    /// An object of that name was there already; it was left as it was.
    Exists,
}

/// Bytes and objects that moved between this process and a remote store.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Traffic {
    /// Requests of every kind (reads, writes, existence checks, listings).
    pub requests: u64,
    pub objects_read: u64,
    pub bytes_read: u64,
    pub objects_written: u64,
    pub bytes_written: u64,
    /// Writes in the background ([`Store::put_new_later`]) that failed: what
    /// they held is made again by whichever build needs it.
    #[serde(skip_serializing_if = "is_zero")]
    pub writes_failed: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl Traffic {
    /// What moved since `before` was taken.
    pub fn since(&self, before: &Traffic) -> Traffic {
        Traffic {
            requests: self.requests - before.requests,
            objects_read: self.objects_read - before.objects_read,
            bytes_read: self.bytes_read - before.bytes_read,
            objects_written: self.objects_written - before.objects_written,
            bytes_written: self.bytes_written - before.bytes_written,
            writes_failed: self.writes_failed - before.writes_failed,
        }
    }
}

/// What runs once a background write ([`Store::put_new_later`]) is done.
pub type Then = Box<dyn FnOnce() + Send>;

/// A store of named objects.
pub trait Store: Send + Sync {
    /// The object's bytes; `None` when there is none of that name.
    fn get(&self, name: &str) -> Result<Option<Vec<u8>>>;
    fn exists(&self, name: &str) -> Result<bool>;
    /// [`Store::get`] of each name, perhaps concurrently (one wait for
    /// them all on a remote store). Here: one after the other.
    fn get_many(&self, names: &[String]) -> Vec<Result<Option<Vec<u8>>>> {
        names.iter().map(|n| self.get(n)).collect()
    }
    /// [`Store::exists`] of each name, perhaps concurrently.
    fn exists_many(&self, names: &[String]) -> Vec<Result<bool>> {
        names.iter().map(|n| self.exists(n)).collect()
    }
    /// Writes the object only where none of that name is.
    fn put_new(&self, name: &str, bytes: &[u8]) -> Result<Put>;
    /// Writes the object, replacing any of that name.
    fn put(&self, name: &str, bytes: &[u8]) -> Result<()>;
    /// Writes the objects in order, each only where none of that name is,
    /// perhaps in the background (the caller goes on computing while they
    /// upload); [`Store::flush`] waits for them. Once all of them are in the
    /// store, `then` runs (on another thread). A failed write stops the
    /// ones after it (an entry is not written without its value) and
    /// `then`, and is counted ([`Traffic::writes_failed`]). Here: at once.
    fn put_new_later(&self, objects: Vec<(String, Vec<u8>)>, then: Then) -> Result<()> {
        for (name, bytes) in objects {
            self.put_new(&name, &bytes)?;
        }
        then();
        Ok(())
    }
    /// Waits for the writes [`Store::put_new_later`] left in the background.
    fn flush(&self) {}
    /// Removes the object (none of that name is no error).
    fn remove(&self, name: &str) -> Result<()>;
    /// The names in folder `dir` (such as `records`) that start with
    /// `prefix`, sorted.
    fn list(&self, dir: &str, prefix: &str) -> Result<Vec<String>>;
    /// What has moved to and from the store so far (zero for a local one).
    fn traffic(&self) -> Traffic {
        Traffic::default()
    }
}

/// A store in a local directory: each object a file, written to a
/// temporary beside it and renamed (or, for [`Store::put_new`],
/// hard-linked) into place.
pub struct DirStore {
    root: PathBuf,
}

static TMP: AtomicU64 = AtomicU64::new(0);

impl DirStore {
    /// The store in `root`. The temporaries of writes that a kill
    /// interrupted are swept at most once an hour (the sweep lists every
    /// entry; a failed write removes its own temporary at once).
    pub fn open(root: PathBuf) -> DirStore {
        let marker = root.join(".swept");
        let due = std::fs::metadata(&marker)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_none_or(|age| age >= std::time::Duration::from_secs(3600));
        if due && root.is_dir() {
            super::remove_stale_temps(&root.join("ac"));
            super::remove_stale_temps(&root.join("records"));
            if let Ok(entries) = std::fs::read_dir(root.join("cas")) {
                for e in entries.flatten() {
                    super::remove_stale_temps(&e.path());
                }
            }
            let _ = std::fs::write(&marker, b"");
        }
        DirStore { root }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    fn path(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// `bytes` in a new temporary beside `path`.
    fn temporary(&self, path: &Path, bytes: &[u8]) -> Result<PathBuf> {
        let dir = path.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let tmp = dir.join(format!(
            ".{}{}.{}",
            super::TEMP_MARK,
            std::process::id(),
            TMP.fetch_add(1, Ordering::Relaxed)
        ));
        // A temporary left by a failed write (a full disk) is removed, so it
        // does not hold the space that later builds need.
        std::fs::write(&tmp, bytes).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::io(path, e)
        })?;
        Ok(tmp)
    }
}

impl Store for DirStore {
    fn get(&self, name: &str) -> Result<Option<Vec<u8>>> {
        let path = self.path(name);
        match std::fs::read(&path) {
            Ok(b) => Ok(Some(b)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(Error::io(&path, e)),
        }
    }

    fn exists(&self, name: &str) -> Result<bool> {
        Ok(self.path(name).is_file())
    }

    fn put_new(&self, name: &str, bytes: &[u8]) -> Result<Put> {
        let path = self.path(name);
        if path.is_file() {
            return Ok(Put::Exists);
        }
        let tmp = self.temporary(&path, bytes)?;
        // A hard link fails where the name exists: the check and the write
        // are one step. A file system without hard links gets the rename
        // (the name checked just before).
        let r = match std::fs::hard_link(&tmp, &path) {
            Ok(()) => Ok(Put::Written),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(Put::Exists),
            Err(_) if path.is_file() => Ok(Put::Exists),
            Err(_) => match std::fs::rename(&tmp, &path) {
                Ok(()) => Ok(Put::Written),
                Err(e) => Err(Error::io(&path, e)),
            },
        };
        let _ = std::fs::remove_file(&tmp);
        r
    }

    fn put(&self, name: &str, bytes: &[u8]) -> Result<()> {
        let path = self.path(name);
        let tmp = self.temporary(&path, bytes)?;
        std::fs::rename(&tmp, &path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::io(&path, e)
        })
    }

    fn remove(&self, name: &str) -> Result<()> {
        let path = self.path(name);
        match std::fs::remove_file(&path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(&path, e)),
            _ => Ok(()),
        }
    }

    fn list(&self, dir: &str, prefix: &str) -> Result<Vec<String>> {
        let d = self.path(dir);
        let entries = match std::fs::read_dir(&d) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(Error::io(&d, e)),
        };
        let mut names: Vec<String> = entries
            .flatten()
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|n| n.starts_with(prefix) && !n.starts_with('.'))
            .collect();
        names.sort();
        Ok(names)
    }
}

/// A remote store: `s3://BUCKET/PREFIX` (AWS S3 or any S3-compatible
/// server) or `file:///PATH` (a file system the machines share), through
/// the `object_store` crate.
///
/// Credentials and endpoints come from the environment as the AWS tools
/// read them (`AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`,
/// `AWS_SESSION_TOKEN`, `AWS_REGION`, `AWS_ENDPOINT_URL`, `AWS_ALLOW_HTTP`
/// for a server without TLS, …), never from the URL, which is refused when
/// it carries any: it is printed and written in scripts.
pub struct RemoteStore {
    url: String,
    store: Arc<dyn ObjectStore>,
    prefix: String,
    runtime: tokio::runtime::Runtime,
    traffic: Arc<[AtomicU64; 6]>,
    /// The background writes not yet waited for ([`Store::put_new_later`]).
    pending: std::sync::Mutex<Vec<tokio::task::JoinHandle<()>>>,
    /// Bounds the background writes in flight (and the memory they hold).
    in_flight: Arc<tokio::sync::Semaphore>,
}

/// Background writes in flight at most, per store.
const WRITES_IN_FLIGHT: usize = 64;

/// Requests of one [`Store::get_many`] or [`Store::exists_many`] in flight
/// at most.
const REQUESTS_AT_ONCE: usize = 32;

impl RemoteStore {
    /// Opens the store that `url` names (nothing is requested yet).
    pub fn open(url: &str) -> Result<RemoteStore> {
        RemoteStore::open_with(url, &[])
    }

    /// [`RemoteStore::open`] with S3 settings that take the place of the
    /// environment's, by `object_store`'s names (`aws_endpoint`,
    /// `aws_access_key_id`, `aws_allow_http` …).
    pub fn open_with(url: &str, config: &[(&str, &str)]) -> Result<RemoteStore> {
        // A URL is quoted in errors without what it should not hold.
        let shown = match url::Url::parse(url) {
            Ok(mut u) if !u.username().is_empty() || u.password().is_some() => {
                let _ = u.set_username("");
                let _ = u.set_password(None);
                u.to_string()
            }
            _ => url.to_string(),
        };
        let bad = |why: String| Error::Parameter(format!("cache URL {}: {why}", excerpt(&shown)));
        let parsed = url::Url::parse(url).map_err(|e| bad(e.to_string()))?;
        if !parsed.username().is_empty() || parsed.password().is_some() {
            return Err(bad(
                "credentials do not belong in the URL (it is printed and written into job \
                 scripts): set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY"
                    .into(),
            ));
        }
        if parsed.query().is_some() || parsed.fragment().is_some() {
            return Err(bad("a query or a fragment is not taken".into()));
        }
        let remote = |what: &str, e: object_store::Error| Error::Store {
            url: url.to_string(),
            what: what.to_string(),
            source: Box::new(e),
        };
        let (store, prefix): (Arc<dyn ObjectStore>, String) = match parsed.scheme() {
            "s3" | "s3a" => {
                let bucket = parsed
                    .host_str()
                    .filter(|b| !b.is_empty())
                    .ok_or_else(|| bad("no bucket (s3://BUCKET/PREFIX)".into()))?;
                let mut builder =
                    object_store::aws::AmazonS3Builder::from_env().with_bucket_name(bucket);
                for (key, value) in config {
                    let key: object_store::aws::AmazonS3ConfigKey =
                        key.parse().map_err(|e| remote("unknown S3 setting", e))?;
                    builder = builder.with_config(key, *value);
                }
                let s3 = builder
                    .build()
                    .map_err(|e| remote("cannot configure S3", e))?;
                (Arc::new(s3), parsed.path().trim_matches('/').to_string())
            }
            "file" => {
                let path = parsed
                    .to_file_path()
                    .map_err(|()| bad("not an absolute local path (file:///PATH)".into()))?;
                std::fs::create_dir_all(&path).map_err(|e| Error::io(&path, e))?;
                let fs = object_store::local::LocalFileSystem::new_with_prefix(&path)
                    .map_err(|e| remote("cannot open the directory", e))?;
                (Arc::new(fs), String::new())
            }
            other => {
                return Err(bad(format!(
                    "scheme {other}:// is not supported (s3://BUCKET/PREFIX or file:///PATH)"
                )));
            }
        };
        // object_store is async; the engine's workers are not. Each request
        // is driven to its end on the calling thread (`block_on`), with two
        // runtime threads for the connections' background work.
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("styledem-store")
            .enable_all()
            .build()
            .map_err(|e| Error::Store {
                url: url.to_string(),
                what: "cannot start the I/O runtime".into(),
                source: Box::new(e),
            })?;
        Ok(RemoteStore {
            url: url.to_string(),
            store,
            prefix,
            runtime,
            traffic: Default::default(),
            pending: Default::default(),
            in_flight: Arc::new(tokio::sync::Semaphore::new(WRITES_IN_FLIGHT)),
        })
    }

    pub fn url(&self) -> &str {
        &self.url
    }

    fn location(&self, name: &str) -> ObjectPath {
        if self.prefix.is_empty() {
            ObjectPath::from(name)
        } else {
            ObjectPath::from(format!("{}/{name}", self.prefix))
        }
    }

    fn fail(&self, what: &str, name: &str, e: object_store::Error) -> Error {
        Error::Store {
            url: self.url.clone(),
            what: format!("{what} {name}"),
            source: Box::new(e),
        }
    }

    fn count(&self, field: usize, n: u64) {
        self.traffic[field].fetch_add(n, Ordering::Relaxed);
    }

    /// What reading object `name` gave, counted.
    fn read_answer(
        &self,
        name: &str,
        r: object_store::Result<impl AsRef<[u8]>>,
    ) -> Result<Option<Vec<u8>>> {
        match r {
            Ok(b) => {
                let b = b.as_ref();
                self.count(OBJECTS_READ, 1);
                self.count(BYTES_READ, b.len() as u64);
                Ok(Some(b.to_vec()))
            }
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(self.fail("cannot read", name, e)),
        }
    }

    /// What looking object `name` up gave.
    fn head_answer(
        &self,
        name: &str,
        r: object_store::Result<object_store::ObjectMeta>,
    ) -> Result<bool> {
        match r {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(self.fail("cannot look up", name, e)),
        }
    }

    fn write(&self, name: &str, bytes: &[u8], mode: PutMode) -> Result<Put> {
        let location = self.location(name);
        let opts = PutOptions {
            mode,
            ..Default::default()
        };
        let payload = PutPayload::from(bytes.to_vec());
        self.count(REQUESTS, 1);
        let r = self
            .runtime
            .block_on(self.store.put_opts(&location, payload, opts));
        match r {
            Ok(_) => {
                self.count(OBJECTS_WRITTEN, 1);
                self.count(BYTES_WRITTEN, bytes.len() as u64);
                Ok(Put::Written)
            }
            Err(object_store::Error::AlreadyExists { .. }) => Ok(Put::Exists),
            Err(e) => Err(self.fail("cannot write", name, e)),
        }
    }
}

impl Store for RemoteStore {
    fn get(&self, name: &str) -> Result<Option<Vec<u8>>> {
        let location = self.location(name);
        self.count(REQUESTS, 1);
        let r = self.runtime.block_on(async {
            let got = self.store.get(&location).await?;
            got.bytes().await
        });
        self.read_answer(name, r)
    }

    fn exists(&self, name: &str) -> Result<bool> {
        let location = self.location(name);
        self.count(REQUESTS, 1);
        let r = self.runtime.block_on(self.store.head(&location));
        self.head_answer(name, r)
    }

    fn get_many(&self, names: &[String]) -> Vec<Result<Option<Vec<u8>>>> {
        self.count(REQUESTS, names.len() as u64);
        let got = self.runtime.block_on(async {
            let requests = names.iter().map(|name| async move {
                let got = self.store.get(&self.location(name)).await?;
                got.bytes().await
            });
            futures_util::stream::iter(requests)
                .buffered(REQUESTS_AT_ONCE)
                .collect::<Vec<_>>()
                .await
        });
        got.into_iter()
            .zip(names)
            .map(|(r, name)| self.read_answer(name, r))
            .collect()
    }

    fn exists_many(&self, names: &[String]) -> Vec<Result<bool>> {
        self.count(REQUESTS, names.len() as u64);
        let got = self.runtime.block_on(
            futures_util::stream::iter(
                names
                    .iter()
                    .map(|n| async move { self.store.head(&self.location(n)).await }),
            )
            .buffered(REQUESTS_AT_ONCE)
            .collect::<Vec<_>>(),
        );
        got.into_iter()
            .zip(names)
            .map(|(r, name)| self.head_answer(name, r))
            .collect()
    }

    fn put_new(&self, name: &str, bytes: &[u8]) -> Result<Put> {
        self.write(name, bytes, PutMode::Create)
    }

    fn put(&self, name: &str, bytes: &[u8]) -> Result<()> {
        self.write(name, bytes, PutMode::Overwrite).map(|_| ())
    }

    fn put_new_later(&self, objects: Vec<(String, Vec<u8>)>, then: Then) -> Result<()> {
        let permit = self
            .runtime
            .block_on(self.in_flight.clone().acquire_owned())
            .map_err(|e| Error::Store {
                url: self.url.clone(),
                what: "cannot queue a write".into(),
                source: Box::new(e),
            })?;
        let objects: Vec<(ObjectPath, Vec<u8>)> = objects
            .into_iter()
            .map(|(name, bytes)| (self.location(&name), bytes))
            .collect();
        let (store, traffic) = (self.store.clone(), self.traffic.clone());
        let task = self.runtime.spawn(async move {
            let _permit = permit;
            let count = |field: usize, n: u64| traffic[field].fetch_add(n, Ordering::Relaxed);
            for (location, bytes) in objects {
                let len = bytes.len() as u64;
                let opts = PutOptions {
                    mode: PutMode::Create,
                    ..Default::default()
                };
                count(REQUESTS, 1);
                match store
                    .put_opts(&location, PutPayload::from(bytes), opts)
                    .await
                {
                    Ok(_) => {
                        count(OBJECTS_WRITTEN, 1);
                        count(BYTES_WRITTEN, len);
                    }
                    Err(object_store::Error::AlreadyExists { .. }) => {}
                    Err(_) => {
                        count(WRITES_FAILED, 1);
                        return;
                    }
                }
            }
            // Local file writes: off the runtime's I/O threads.
            let _ = tokio::task::spawn_blocking(then).await;
        });
        let mut pending = self.pending.lock().unwrap_or_else(|e| e.into_inner());
        pending.retain(|t| !t.is_finished());
        pending.push(task);
        Ok(())
    }

    fn flush(&self) {
        let tasks = std::mem::take(&mut *self.pending.lock().unwrap_or_else(|e| e.into_inner()));
        self.runtime.block_on(async {
            for t in tasks {
                let _ = t.await;
            }
        });
    }

    fn remove(&self, name: &str) -> Result<()> {
        let location = self.location(name);
        self.count(REQUESTS, 1);
        match self.runtime.block_on(self.store.delete(&location)) {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(self.fail("cannot remove", name, e)),
        }
    }

    fn list(&self, dir: &str, prefix: &str) -> Result<Vec<String>> {
        let location = self.location(dir);
        self.count(REQUESTS, 1);
        let listed = self
            .runtime
            .block_on(self.store.list_with_delimiter(Some(&location)))
            .map_err(|e| self.fail("cannot list", dir, e))?;
        let mut names: Vec<String> = listed
            .objects
            .iter()
            .filter_map(|o| o.location.filename().map(str::to_string))
            .filter(|n| n.starts_with(prefix))
            .collect();
        names.sort();
        Ok(names)
    }

    fn traffic(&self) -> Traffic {
        let t = |i: usize| self.traffic[i].load(Ordering::Relaxed);
        Traffic {
            requests: t(REQUESTS),
            objects_read: t(OBJECTS_READ),
            bytes_read: t(BYTES_READ),
            objects_written: t(OBJECTS_WRITTEN),
            bytes_written: t(BYTES_WRITTEN),
            writes_failed: t(WRITES_FAILED),
        }
    }
}

// The counters of `RemoteStore::traffic`, by [`Traffic`]'s fields.
const REQUESTS: usize = 0;
const OBJECTS_READ: usize = 1;
const BYTES_READ: usize = 2;
const OBJECTS_WRITTEN: usize = 3;
const BYTES_WRITTEN: usize = 4;
const WRITES_FAILED: usize = 5;

impl Drop for RemoteStore {
    /// The writes still in the background finish before the runtime
    /// stops (which would cancel them).
    fn drop(&mut self) {
        self.flush();
    }
}

/// Whether `cache` names a remote store (a URL such as `s3://…` or
/// `file://…`) rather than a local directory.
pub fn is_url(cache: &str) -> bool {
    cache.split_once("://").is_some_and(|(scheme, _)| {
        !scheme.is_empty()
            && scheme
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"+.-".contains(&b))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stores(dir: &Path) -> Vec<Box<dyn Store>> {
        let url = url::Url::from_directory_path(dir.join("remote")).unwrap();
        vec![
            Box::new(DirStore::open(dir.join("local"))),
            Box::new(RemoteStore::open(url.as_str()).unwrap()),
        ]
    }

    #[test]
    fn writes_left_in_the_background_are_all_there_after_a_flush() {
        let dir = tempfile::tempdir().unwrap();
        for s in stores(dir.path()) {
            assert_eq!(s.put_new("cas/00/kept", b"first").unwrap(), Put::Written);
            // More writes than may be in flight at once, each a value and its
            // entry; one value already there is left as it was.
            let done = Arc::new(AtomicU64::new(0));
            let then = || -> Then {
                let done = done.clone();
                Box::new(move || {
                    done.fetch_add(1, Ordering::Relaxed);
                })
            };
            for i in 0..2 * WRITES_IN_FLIGHT {
                s.put_new_later(
                    vec![
                        (format!("cas/00/v{i}"), vec![i as u8; 3000]),
                        (format!("ac/e{i}"), format!("entry {i}").into_bytes()),
                    ],
                    then(),
                )
                .unwrap();
            }
            s.put_new_later(vec![("cas/00/kept".into(), b"second".to_vec())], then())
                .unwrap();
            s.flush();
            // Each batch's `then` ran once it was in the store (an object
            // already there counts as written).
            assert_eq!(
                done.load(Ordering::Relaxed),
                2 * WRITES_IN_FLIGHT as u64 + 1
            );
            for i in 0..2 * WRITES_IN_FLIGHT {
                assert_eq!(
                    s.get(&format!("cas/00/v{i}")).unwrap(),
                    Some(vec![i as u8; 3000])
                );
                let entry = s.get(&format!("ac/e{i}")).unwrap().unwrap();
                assert_eq!(entry, format!("entry {i}").into_bytes());
            }
            assert_eq!(
                s.get("cas/00/kept").unwrap().as_deref(),
                Some(&b"first"[..])
            );
            assert_eq!(s.traffic().writes_failed, 0);
        }
    }

    #[test]
    fn put_new_writes_once_and_racing_writers_leave_one_object() {
        let dir = tempfile::tempdir().unwrap();
        for s in stores(dir.path()) {
            assert_eq!(s.get("ac/x").unwrap(), None);
            assert_eq!(s.put_new("ac/x", b"first").unwrap(), Put::Written);
            assert_eq!(s.put_new("ac/x", b"second").unwrap(), Put::Exists);
            assert_eq!(s.get("ac/x").unwrap().as_deref(), Some(&b"first"[..]));
            // Eight writers at once on one new name: one wins, the object
            // is one of theirs, whole.
            let wins: usize = std::thread::scope(|scope| {
                let hs: Vec<_> = (0..8u8)
                    .map(|i| {
                        let s = &s;
                        scope.spawn(move || s.put_new("cas/ab/race", &[i; 4096]).unwrap())
                    })
                    .collect();
                hs.into_iter()
                    .map(|h| (h.join().unwrap() == Put::Written) as usize)
                    .sum()
            });
            assert_eq!(wins, 1);
            let got = s.get("cas/ab/race").unwrap().unwrap();
            assert_eq!(got.len(), 4096);
            assert!(got.iter().all(|&b| b == got[0]));
            s.put("records/r-1.json", b"1").unwrap();
            s.put("records/r-1.json", b"2").unwrap();
            s.put("records/q.json", b"3").unwrap();
            assert_eq!(s.list("records", "r-").unwrap(), ["r-1.json"]);
            assert_eq!(s.get("records/r-1.json").unwrap().unwrap(), b"2");
            s.remove("ac/x").unwrap();
            s.remove("ac/x").unwrap();
            assert!(!s.exists("ac/x").unwrap());
        }
    }

    #[test]
    fn urls_with_credentials_or_unknown_schemes_are_refused() {
        for (url, says) in [
            ("s3://key:secret@bucket/p", "credentials"),
            ("s3://bucket/p?token=x", "query"),
            ("gs://bucket/p", "not supported"),
            ("s3:///p", "no bucket"),
        ] {
            let e = RemoteStore::open(url).err().unwrap().to_string();
            assert!(e.contains(says), "{url}: {e}");
            assert!(!e.contains("secret"), "{e}");
        }
        assert!(is_url("s3://b/p") && is_url("file:///tmp/x"));
        assert!(!is_url("cache") && !is_url("./a://b") && !is_url("C:\\x"));
    }
}
