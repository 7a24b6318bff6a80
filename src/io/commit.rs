//! Output transactions: a build stages every file its exports write as a
//! temporary beside its target and renames them over their targets together
//! at the end, so that a build killed at any moment leaves the complete old
//! set of outputs or (once recovered) the complete new set, never a mix.
//!
//! A journal in the output directory, `.styledem-journal.PID.N`, records one
//! JSON line at a time: each temporary before it is created, then every
//! rename and removal the commit will do, then `"Commit"`, the commit point.
//! [`recover`], which every build runs first in its output directory, finishes
//! the journal of a process that is gone: committed, the renames and removals
//! not yet done are done; not committed, its temporaries are deleted. Then the
//! journal goes. A line cut short by a kill is not a line: the journal reads
//! up to it.
//!
//! POSIX has no rename of several files at once; a journal rolled forward is
//! what databases and package managers use for the same reason.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// What names a journal: `.` + this + `PID.N`.
pub const JOURNAL_MARK: &str = "styledem-journal.";

/// What names a transaction's temporary: `.NAME.` + this + `PID.N[.EXT]`.
/// Not swept by [`super::remove_stale_temps`]: only the journal that names
/// them decides whether they are renamed or deleted.
pub const STAGED_MARK: &str = "styledem-txn.";

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// One journal line.
#[derive(Debug, Serialize, Deserialize)]
enum Entry {
    /// A temporary, recorded before it is created.
    Temp(PathBuf),
    /// At commit: the temporary is renamed over the target.
    Rename(PathBuf, PathBuf),
    /// At commit: the file is removed.
    Remove(PathBuf),
    /// The commit point: from here the transaction is rolled forward.
    Commit,
}

/// A set of output files replaced together (see the module's documentation).
/// Dropped without [`Transaction::commit`], it deletes its temporaries.
pub struct Transaction {
    root: PathBuf,
    journal: PathBuf,
    file: Option<File>,
    temps: Vec<PathBuf>,
    renames: Vec<(PathBuf, PathBuf)>,
    removals: Vec<PathBuf>,
    finished: bool,
}

/// Refuses a target that is a directory: an output may replace a file,
/// never a directory.
pub fn refuse_directory(target: &Path) -> Result<()> {
    if target.symlink_metadata().is_ok_and(|m| m.is_dir()) {
        return Err(Error::io(
            target,
            std::io::Error::new(
                std::io::ErrorKind::IsADirectory,
                "is a directory, not a file this export may replace",
            ),
        ));
    }
    Ok(())
}

impl Transaction {
    /// Starts a transaction whose journal lives in `root` (the output
    /// directory), after recovering what dead processes left there.
    pub fn begin(root: &Path) -> Transaction {
        recover(root);
        let journal = root.join(format!(
            ".{JOURNAL_MARK}{}.{}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        Transaction {
            root: root.to_path_buf(),
            journal,
            file: None,
            temps: Vec::new(),
            renames: Vec::new(),
            removals: Vec::new(),
            finished: false,
        }
    }

    /// A new temporary beside `target` (same extension, so that writers that
    /// go by it write the same format), journaled before it exists, with its
    /// sidecar's name journaled too. Creates `target`'s directory. A
    /// target that is a directory is refused here, before anything is
    /// written, rather than when the build commits.
    pub fn temp(&mut self, target: &Path) -> Result<PathBuf> {
        refuse_directory(target)?;
        let dir = match target.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = target
            .file_name()
            .ok_or_else(|| Error::encode(target, "the output path has no file name"))?
            .to_string_lossy()
            .into_owned();
        let ext = target
            .extension()
            .map(|e| format!(".{}", e.to_string_lossy()))
            .unwrap_or_default();
        let tmp = dir.join(format!(
            ".{name}.{STAGED_MARK}{}.{}{ext}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let sidecar = super::sidecar::sidecar_path(&tmp);
        self.append(&[Entry::Temp(tmp.clone()), Entry::Temp(sidecar.clone())])?;
        self.temps.push(tmp.clone());
        self.temps.push(sidecar);
        Ok(tmp)
    }

    /// At commit, `tmp` (from [`Transaction::temp`]) replaces `target`.
    pub fn rename(&mut self, tmp: PathBuf, target: PathBuf) {
        self.renames.push((tmp, target));
    }

    /// At commit, `target` is removed.
    pub fn remove(&mut self, target: PathBuf) {
        self.removals.push(target);
    }

    /// Journals the renames and removals and the commit point, then does
    /// them. An error after the commit point leaves the journal for
    /// [`recover`] to finish.
    pub fn commit(mut self) -> Result<()> {
        self.finished = true;
        if self.renames.is_empty() && self.removals.is_empty() {
            self.discard();
            return Ok(());
        }
        let mut entries: Vec<Entry> = self
            .renames
            .iter()
            .map(|(t, r)| Entry::Rename(t.clone(), r.clone()))
            .chain(self.removals.iter().cloned().map(Entry::Remove))
            .collect();
        entries.push(Entry::Commit);
        if let Err(e) = self.append(&entries) {
            self.discard();
            return Err(e);
        }
        for (tmp, target) in &self.renames {
            std::fs::rename(tmp, target).map_err(|e| Error::io(target, e))?;
        }
        for p in &self.removals {
            match std::fs::remove_file(p) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(Error::io(p, e));
                }
                _ => {}
            }
        }
        self.discard();
        Ok(())
    }

    /// Deletes the temporaries left (those not renamed) and the journal.
    fn discard(&mut self) {
        for t in &self.temps {
            let _ = std::fs::remove_file(t);
        }
        self.file = None;
        let _ = std::fs::remove_file(&self.journal);
    }

    /// Appends entries to the journal (created on the first), one line each,
    /// in one write.
    fn append(&mut self, entries: &[Entry]) -> Result<()> {
        let mut bytes = Vec::new();
        for e in entries {
            let e = self.relative(e);
            serde_json::to_writer(&mut bytes, &e)
                .map_err(|err| Error::encode(&self.journal, err.to_string()))?;
            bytes.push(b'\n');
        }
        if self.file.is_none() {
            std::fs::create_dir_all(&self.root).map_err(|e| Error::io(&self.root, e))?;
            let f = OpenOptions::new()
                .append(true)
                .create_new(true)
                .open(&self.journal)
                .map_err(|e| Error::io(&self.journal, e))?;
            self.file = Some(f);
        }
        let f = self.file.as_mut().expect("opened above");
        f.write_all(&bytes).map_err(|e| Error::io(&self.journal, e))
    }

    /// Paths under the root are journaled relative to it, so that a moved
    /// output directory still recovers.
    fn relative(&self, e: &Entry) -> Entry {
        let rel = |p: &Path| {
            p.strip_prefix(&self.root)
                .map_or_else(|_| p.to_path_buf(), Path::to_path_buf)
        };
        match e {
            Entry::Temp(p) => Entry::Temp(rel(p)),
            Entry::Rename(a, b) => Entry::Rename(rel(a), rel(b)),
            Entry::Remove(p) => Entry::Remove(rel(p)),
            Entry::Commit => Entry::Commit,
        }
    }
}

impl Drop for Transaction {
    fn drop(&mut self) {
        if !self.finished {
            self.discard();
        }
    }
}

/// Finishes the journals in `root` whose process is gone (see the module's
/// documentation). Returns how many were finished; errors are ignored (what
/// cannot be renamed or deleted now stays for a later try).
pub fn recover(root: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(root) else {
        return 0;
    };
    let mut finished = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name.to_str().and_then(journal_owner) else {
            continue;
        };
        let path = e.path();
        if pid == std::process::id()
            || super::process_alive(pid, &path)
            || !e.file_type().is_ok_and(|t| t.is_file())
        {
            continue;
        }
        if finish(root, &path) {
            finished += 1;
        }
    }
    finished
}

/// Rolls one dead journal forward or back; whether it is gone.
fn finish(root: &Path, journal: &Path) -> bool {
    let Ok(file) = File::open(journal) else {
        return false;
    };
    let mut lines = Vec::new();
    let mut reader = std::io::BufReader::new(file);
    loop {
        let mut line = Vec::new();
        match reader.read_until(b'\n', &mut line) {
            Ok(0) | Err(_) => break,
            // A last line without its end was cut short: not a line.
            Ok(_) if line.last() != Some(&b'\n') => break,
            Ok(_) => match serde_json::from_slice::<Entry>(&line) {
                Ok(entry) => lines.push(entry),
                Err(_) => break,
            },
        }
    }
    let abs = |p: &Path| root.join(p);
    let committed = lines.iter().any(|e| matches!(e, Entry::Commit));
    let mut ok = true;
    if committed {
        for e in &lines {
            match e {
                Entry::Rename(tmp, target) => {
                    let tmp = abs(tmp);
                    if tmp.symlink_metadata().is_ok_and(|m| m.is_file())
                        && std::fs::rename(&tmp, abs(target)).is_err()
                    {
                        ok = false;
                    }
                }
                Entry::Remove(p) => {
                    let p = abs(p);
                    if p.symlink_metadata().is_ok_and(|m| m.is_file())
                        && std::fs::remove_file(&p).is_err()
                    {
                        ok = false;
                    }
                }
                _ => {}
            }
        }
    }
    if !ok {
        return false;
    }
    let mut dirs = std::collections::BTreeSet::new();
    for e in &lines {
        if let Entry::Temp(p) = e {
            let p = abs(p);
            if p.symlink_metadata().is_ok_and(|m| m.is_file()) {
                let _ = std::fs::remove_file(&p);
            }
            if let Some(d) = p.parent() {
                dirs.insert(d.to_path_buf());
            }
        }
    }
    // A writer killed inside a temporary's own atomic write left its
    // temporary beside it.
    for d in dirs {
        super::remove_stale_temps(&d);
    }
    std::fs::remove_file(journal).is_ok()
}

/// The process id in a journal's name, if it is one.
fn journal_owner(name: &str) -> Option<u32> {
    let tail = name.strip_prefix('.')?.strip_prefix(JOURNAL_MARK)?;
    let (pid, n) = tail.split_once('.')?;
    n.parse::<u64>().ok()?;
    pid.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A journal as a killed process leaves it: written by hand with a pid
    /// no process has.
    fn dead_journal(root: &Path, lines: &[Entry], cut: Option<&str>) -> PathBuf {
        let path = root.join(format!(".{JOURNAL_MARK}{}.0", u32::MAX - 1));
        let mut text = String::new();
        for l in lines {
            text.push_str(&serde_json::to_string(l).unwrap());
            text.push('\n');
        }
        if let Some(c) = cut {
            text.push_str(c);
        }
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn a_commit_replaces_every_file_or_none() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        std::fs::write(root.join("a"), "old a").unwrap();
        std::fs::write(root.join("gone"), "old").unwrap();
        let mut t = Transaction::begin(root);
        let ta = t.temp(&root.join("a")).unwrap();
        std::fs::write(&ta, "new a").unwrap();
        let tb = t.temp(&root.join("sub/b")).unwrap();
        std::fs::write(&tb, "new b").unwrap();
        t.rename(ta, root.join("a"));
        t.rename(tb, root.join("sub/b"));
        t.remove(root.join("gone"));
        // Before the commit nothing has changed.
        assert_eq!(std::fs::read_to_string(root.join("a")).unwrap(), "old a");
        assert!(!root.join("sub/b").exists());
        t.commit().unwrap();
        assert_eq!(std::fs::read_to_string(root.join("a")).unwrap(), "new a");
        assert_eq!(
            std::fs::read_to_string(root.join("sub/b")).unwrap(),
            "new b"
        );
        assert!(!root.join("gone").exists());
        let names = |d: &Path| {
            let mut v: Vec<String> = std::fs::read_dir(d)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        };
        assert_eq!(names(root), ["a", "sub"], "no journal or temporary left");
        assert_eq!(names(&root.join("sub")), ["b"]);

        // Dropped without commit: the temporaries go, the targets stay.
        let mut t = Transaction::begin(root);
        let ta = t.temp(&root.join("a")).unwrap();
        std::fs::write(&ta, "newer a").unwrap();
        t.rename(ta, root.join("a"));
        drop(t);
        assert_eq!(std::fs::read_to_string(root.join("a")).unwrap(), "new a");
        assert_eq!(names(root), ["a", "sub"]);
    }

    #[test]
    fn a_dead_committed_journal_is_rolled_forward_and_an_uncommitted_one_back() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        // Killed after the commit point, with one of two renames done.
        std::fs::write(root.join("a"), "new a").unwrap();
        std::fs::write(root.join("b"), "old b").unwrap();
        std::fs::write(root.join(".b.tmp"), "new b").unwrap();
        std::fs::write(root.join("stale"), "old").unwrap();
        let j = dead_journal(
            root,
            &[
                Entry::Temp(".a.tmp".into()),
                Entry::Temp(".b.tmp".into()),
                Entry::Rename(".a.tmp".into(), "a".into()),
                Entry::Rename(".b.tmp".into(), "b".into()),
                Entry::Remove("stale".into()),
                Entry::Commit,
            ],
            None,
        );
        assert_eq!(recover(root), 1);
        assert!(!j.exists());
        assert_eq!(std::fs::read_to_string(root.join("a")).unwrap(), "new a");
        assert_eq!(std::fs::read_to_string(root.join("b")).unwrap(), "new b");
        assert!(!root.join("stale").exists());
        assert!(!root.join(".b.tmp").exists());

        // Killed while writing the commit's lines: the last one cut short.
        std::fs::write(root.join(".c.tmp"), "new c").unwrap();
        std::fs::write(root.join("c"), "old c").unwrap();
        let j = dead_journal(
            root,
            &[
                Entry::Temp(".c.tmp".into()),
                Entry::Rename(".c.tmp".into(), "c".into()),
            ],
            Some("\"Comm"),
        );
        assert_eq!(recover(root), 1);
        assert!(!j.exists());
        assert_eq!(std::fs::read_to_string(root.join("c")).unwrap(), "old c");
        assert!(!root.join(".c.tmp").exists(), "the temporary is deleted");
    }

    #[test]
    fn a_live_process_journal_is_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        // This process's own journal, as a concurrent transaction's.
        let mut t = Transaction::begin(root);
        let ta = t.temp(&root.join("a")).unwrap();
        std::fs::write(&ta, "x").unwrap();
        assert_eq!(recover(root), 0);
        assert!(ta.exists());
        drop(t);
        assert!(!ta.exists());
    }
}
