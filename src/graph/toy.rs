//! A toy vocabulary for the engine's own tests: lists of numbers and
//! text, and a handful of kinds (constants, a patch-wise sum, a two-stage
//! patch-wise ring sum, rounding, a label, a sink that writes a file). No terrain, no corpus, no models.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::artifacts::Artifacts;
use super::node::{EngineValue, FieldError, Input, NodeKind, Output, RunContext, Ty};
use crate::error::{Error, Result};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum T {
    Nums,
    Text,
}

impl std::fmt::Display for T {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            T::Nums => "list of numbers",
            T::Text => "text",
        })
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Val {
    Nums(Vec<f64>),
    Text(String),
}

impl EngineValue for Val {
    type Type = T;
    const FORMAT: u32 = 1;

    fn value_type(&self) -> T {
        match self {
            Val::Nums(_) => T::Nums,
            Val::Text(_) => T::Text,
        }
    }

    fn to_bytes(&self) -> Vec<u8> {
        match self {
            Val::Nums(v) => std::iter::once(b'n')
                .chain(v.iter().flat_map(|x| x.to_le_bytes()))
                .collect(),
            Val::Text(s) => std::iter::once(b't').chain(s.bytes()).collect(),
        }
    }

    fn from_bytes(b: &[u8]) -> Result<Val> {
        let bad = || Error::parameter("corrupt toy value");
        match b.split_first() {
            Some((b'n', rest)) if rest.len() % 8 == 0 => Ok(Val::Nums(
                rest.chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                    .collect(),
            )),
            Some((b't', rest)) => String::from_utf8(rest.to_vec())
                .map(Val::Text)
                .map_err(|_| bad()),
            _ => Err(bad()),
        }
    }

    fn size_bytes(&self) -> usize {
        self.to_bytes().len()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Toy {
    Const {
        values: Vec<f64>,
    },
    /// Element by element, each element a patch of the per-patch cache.
    Sum {
        a: String,
        b: String,
    },
    /// Two patch-wise stages: `s = a + b` element by element (kept whole,
    /// as a cascade's coarse stage), then `s[k] + s[k + 1]` (the last
    /// element's neighbour the first), so that the second stage's patches
    /// need the whole first stage.
    Ring {
        a: String,
        b: String,
    },
    Round {
        input: String,
    },
    Label {
        input: String,
    },
    /// Writes its input, one number a line, to `path`.
    Sink {
        input: String,
        path: String,
    },
}

const NUMS: &[T] = &[T::Nums];

impl NodeKind for Toy {
    type Value = Val;

    fn kinds() -> &'static [&'static str] {
        &["Const", "Sum", "Ring", "Round", "Label", "Sink"]
    }

    fn kind(&self) -> &'static str {
        match self {
            Toy::Const { .. } => "Const",
            Toy::Sum { .. } => "Sum",
            Toy::Ring { .. } => "Ring",
            Toy::Round { .. } => "Round",
            Toy::Label { .. } => "Label",
            Toy::Sink { .. } => "Sink",
        }
    }

    fn version(&self) -> u32 {
        1
    }

    fn inputs(&self) -> Vec<Input<'_, T>> {
        fn i<'a>(field: &'static str, node: &'a str) -> Input<'a, T> {
            Input {
                field,
                node,
                accepts: NUMS,
            }
        }
        match self {
            Toy::Const { .. } => vec![],
            Toy::Sum { a, b } | Toy::Ring { a, b } => vec![i("a", a), i("b", b)],
            Toy::Round { input } | Toy::Label { input } | Toy::Sink { input, .. } => {
                vec![i("input", input)]
            }
        }
    }

    fn output_type(&self, _: &Path, _: &[Ty<T>]) -> std::result::Result<Ty<T>, FieldError> {
        Ok(Ty::plain(match self {
            Toy::Label { .. } => T::Text,
            _ => T::Nums,
        }))
    }

    fn check(&self) -> std::result::Result<(), FieldError> {
        match self {
            Toy::Const { values } if values.iter().any(|v| !v.is_finite()) => {
                Err(("values", "values must be numbers".into()))
            }
            _ => Ok(()),
        }
    }

    fn run(&self, ctx: &RunContext<'_, Val>, inputs: &[&Val]) -> Result<Val> {
        let nums = |v: &Val| match v {
            Val::Nums(n) => Ok(n.clone()),
            Val::Text(_) => Err(Error::parameter("numbers expected")),
        };
        Ok(match self {
            Toy::Const { values } => Val::Nums(values.clone()),
            Toy::Sum { .. } => {
                let (a, b) = (nums(inputs[0])?, nums(inputs[1])?);
                if a.len() != b.len() {
                    return Err(Error::input("b", "a and b differ in length"));
                }
                let sum = |k: usize| a[k] + b[k];
                let parts = |k: usize| [a[k], b[k]];
                match patches(ctx, a.len(), &[], ctx.assemble(), &parts, &sum)? {
                    Some(out) if ctx.assemble() => Val::Nums(out),
                    _ => return Err(Error::Deferred),
                }
            }
            Toy::Ring { .. } => {
                let (a, b) = (nums(inputs[0])?, nums(inputs[1])?);
                if a.len() != b.len() || a.is_empty() {
                    return Err(Error::input("b", "a and b differ in length"));
                }
                let n = a.len();
                let first = Val::Text("first".into()).digest();
                let s = ctx.stage(
                    &[inputs[0].digest(), inputs[1].digest()],
                    &[first],
                    &|| Ok(n),
                    || {
                        // A shard makes its own patches first, then looks
                        // for all (as the cascade's coarse stage does).
                        let sum = |k: usize| a[k] + b[k];
                        let parts = |k: usize| [a[k], b[k]];
                        if ctx.sharded() {
                            patches(ctx, n, &[first], false, &parts, &sum)?;
                        }
                        patches(ctx, n, &[first], true, &parts, &sum)?
                            .map(Val::Nums)
                            .ok_or(Error::Deferred)
                    },
                )?;
                let s = nums(&s)?;
                let ring = |k: usize| s[k] + s[(k + 1) % n];
                let parts = |k: usize| [s[k], s[(k + 1) % n]];
                let second = Val::Text("second".into()).digest();
                match patches(ctx, n, &[second], ctx.assemble(), &parts, &ring)? {
                    Some(out) if ctx.assemble() => Val::Nums(out),
                    _ => return Err(Error::Deferred),
                }
            }
            Toy::Round { .. } => Val::Nums(nums(inputs[0])?.iter().map(|v| v.round()).collect()),
            Toy::Label { .. } => Val::Text(format!("{:?}", nums(inputs[0])?)),
            Toy::Sink { .. } => inputs[0].clone(),
        })
    }

    fn patch_stages(&self, _: &[Ty<<Self::Value as EngineValue>::Type>]) -> usize {
        match self {
            Toy::Sum { .. } => 1,
            Toy::Ring { .. } => 2,
            _ => 0,
        }
    }

    fn outputs(&self) -> Vec<Output<'_>> {
        match self {
            Toy::Sink { path, .. } => vec![Output {
                field: "path",
                path,
            }],
            _ => vec![],
        }
    }

    fn write(&self, value: &Val, out: &mut Artifacts<'_>) -> Result<()> {
        let Toy::Sink { path, .. } = self else {
            return Ok(());
        };
        let Val::Nums(n) = value else {
            return Err(Error::parameter("numbers expected"));
        };
        let text: String = n.iter().map(|v| format!("{v}\n")).collect();
        out.bytes("path", Path::new(path), text.as_bytes())
    }
}

/// `n` patches, patch `k` the number `f(k)` made from the two numbers
/// `parts(k)` (and the digests `shared`), through the per-patch cache; `None`
/// where another shard's is not there yet (or, not `whole`, not looked up).
fn patches(
    ctx: &RunContext<'_, Val>,
    n: usize,
    shared: &[crate::digest::Digest],
    whole: bool,
    parts: &dyn Fn(usize) -> [f64; 2],
    f: &dyn Fn(usize) -> f64,
) -> Result<Option<Vec<f64>>> {
    let digests = |k: usize| parts(k).map(|x| Val::Nums(vec![x]).digest());
    let ahead: Vec<_> = (0..n)
        .map(|k| (k, digests(k).to_vec(), shared.to_vec()))
        .collect();
    ctx.prefetch(&ahead, whole);
    let mut out = Vec::with_capacity(n);
    let mut complete = true;
    for k in 0..n {
        let parts = digests(k);
        match ctx.per_patch(k, &parts, shared, whole, || Ok(Val::Nums(vec![f(k)])))? {
            Some(v) => match v.as_ref() {
                Val::Nums(v) => out.extend(v),
                Val::Text(_) => return Err(Error::parameter("numbers expected")),
            },
            None => complete = false,
        }
    }
    Ok(complete.then_some(out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::eval::{BuildOptions, BuildReport, OutputStatus, Status, build};
    use crate::graph::{Cache, GraphErrorKind, parse};
    use crate::io::store::Store as _;
    use std::sync::Mutex;

    struct Bench {
        dir: tempfile::TempDir,
    }

    impl Bench {
        fn new() -> Bench {
            Bench {
                dir: tempfile::tempdir().unwrap(),
            }
        }

        fn cache(&self) -> Cache<Val> {
            Cache::new(Some(self.dir.path().join("cache")), 1 << 20)
        }

        fn opts(&self, locked: bool) -> BuildOptions {
            BuildOptions {
                out_dir: self.dir.path().join("out"),
                jobs: Some(2),
                explain: true,
                locked,
                allow_outside_out: false,
                shard: None,
                values: false,
            }
        }

        fn build(
            &self,
            nodes: &str,
            cache: &Cache<Val>,
            locked: bool,
        ) -> std::result::Result<BuildReport<Val>, crate::graph::GraphError> {
            let path = self.dir.path().join("g.ron");
            let g = parse::<Toy>(&path, &format!("Graph(format: 1, nodes: {{ {nodes} }})"))?;
            build(&g, cache, &self.opts(locked), &|_| {})
        }
    }

    fn status(r: &BuildReport<Val>, id: &str) -> Status {
        r.nodes.iter().find(|n| n.id == id).unwrap().status
    }

    const CHAIN: &str = r#""a": Const(values: [1.2, 2.0]), "r": Round(input: "a"),
        "b": Const(values: [10.0, 20.0]), "s": Sum(a: "r", b: "b"),
        "out": Sink(input: "s", path: "s.txt")"#;

    #[test]
    fn builds_writes_and_caches_everything() {
        let t = Bench::new();
        let cache = t.cache();
        let r = t.build(CHAIN, &cache, false).unwrap();
        assert_eq!(r.computed, 5);
        assert_eq!(r.outputs[0].status, OutputStatus::Written);
        let out = t.dir.path().join("out/s.txt");
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "11\n22\n");
        // A second build, in a new process's memory: every node from disk.
        let r = t.build(CHAIN, &t.cache(), false).unwrap();
        assert_eq!((r.computed, r.cached), (0, 5));
        assert_eq!(r.outputs[0].status, OutputStatus::Unchanged);
    }

    #[test]
    fn an_upstream_change_to_the_same_value_stops_there() {
        let t = Bench::new();
        let cache = t.cache();
        t.build(CHAIN, &cache, false).unwrap();
        // 1.2 → 1.4 rounds to 1 all the same: Round recomputes, the rest not.
        let r = t
            .build(&CHAIN.replace("1.2", "1.4"), &cache, false)
            .unwrap();
        assert_eq!(status(&r, "a"), Status::Computed);
        assert_eq!(status(&r, "r"), Status::Computed);
        assert_eq!(status(&r, "s"), Status::Cached);
        assert_eq!(status(&r, "out"), Status::Cached);
        let why = r.nodes.iter().find(|n| n.id == "r").unwrap();
        assert_eq!(why.reason.as_deref(), Some("input input changed"));
    }

    #[test]
    fn a_changed_patch_recomputes_alone() {
        let t = Bench::new();
        let cache = t.cache();
        let nodes = |b: &str| {
            format!(
                r#""a": Const(values: [1.0, 2.0, 3.0, 4.0]), "b": Const(values: {b}),
                "s": Sum(a: "a", b: "b")"#
            )
        };
        let r = t
            .build(&nodes("[1.0, 1.0, 1.0, 1.0]"), &cache, false)
            .unwrap();
        let s = r.nodes.iter().find(|n| n.id == "s").unwrap();
        assert_eq!(s.patches.map(|p| (p.computed, p.cached)), Some((4, 0)));
        let r = t
            .build(&nodes("[1.0, 1.0, 5.0, 1.0]"), &cache, false)
            .unwrap();
        let s = r.nodes.iter().find(|n| n.id == "s").unwrap();
        assert_eq!(s.status, Status::Computed);
        assert_eq!(s.patches.map(|p| (p.computed, p.cached)), Some((1, 3)));
        assert_eq!(r.values["s"].as_ref(), &Val::Nums(vec![2.0, 3.0, 8.0, 5.0]));
    }

    #[test]
    fn corrupt_entries_are_recomputed_not_trusted() {
        let t = Bench::new();
        let first = t.build(CHAIN, &t.cache(), false).unwrap();
        // Flip a byte of every stored value.
        let cas = t.dir.path().join("cache/cas");
        for d in std::fs::read_dir(&cas).unwrap() {
            for f in std::fs::read_dir(d.unwrap().path()).unwrap() {
                let p = f.unwrap().path();
                let mut b = std::fs::read(&p).unwrap();
                b[0] ^= 0xff;
                std::fs::write(&p, b).unwrap();
            }
        }
        let r = t.build(CHAIN, &t.cache(), false).unwrap();
        // The sink's value is the sum's, one stored object: once the sum
        // is recomputed and stored again, the sink finds it intact.
        for id in ["a", "r", "b", "s"] {
            assert_eq!(status(&r, id), Status::Computed, "{id}");
        }
        let reason = r.nodes[0].reason.as_deref().unwrap();
        assert!(reason.contains("corrupt"), "{reason}");
        let digests = |r: &BuildReport<Val>| -> Vec<String> {
            r.nodes.iter().map(|n| n.digest.clone()).collect()
        };
        assert_eq!(digests(&r), digests(&first));
    }

    #[test]
    fn a_cached_value_that_no_node_needs_is_not_read() {
        let t = Bench::new();
        let first = t.build(CHAIN, &t.cache(), false).unwrap();
        // The first constant's stored value made unreadable.
        let digest = &first.nodes.iter().find(|n| n.id == "a").unwrap().digest;
        let object = t
            .dir
            .path()
            .join("cache/cas")
            .join(&digest[..2])
            .join(digest);
        std::fs::write(&object, b"garbage").unwrap();
        // Every node is cached, and only the sink's value (the sum's) is
        // read, to compare the output: the constant's is never opened.
        let r = t.build(CHAIN, &t.cache(), false).unwrap();
        assert_eq!((r.computed, r.cached), (0, 5));
        assert_eq!(std::fs::read(&object).unwrap(), b"garbage");
        assert!(!r.values.contains_key("a") && r.values.contains_key("out"));
        // A node that must run reads its inputs: the bad one is found out
        // and computed again.
        let changed = CHAIN.replace(r#""r": Round(input: "a")"#, r#""r": Sum(a: "a", b: "a")"#);
        let r = t.build(&changed, &t.cache(), false).unwrap();
        assert_eq!(status(&r, "a"), Status::Computed);
        assert_eq!(status(&r, "r"), Status::Computed);
        assert_ne!(std::fs::read(&object).unwrap(), b"garbage");
    }

    #[test]
    fn cycles_and_wrong_types_are_refused_at_their_node() {
        let t = Bench::new();
        let e = t
            .build(
                r#""a": Round(input: "b"), "b": Round(input: "a")"#,
                &t.cache(),
                false,
            )
            .unwrap_err();
        assert_eq!(e.kind, GraphErrorKind::Cycle);
        assert!(e.message.contains("a, b"), "{}", e.message);
        let e = t
            .build(
                r#""a": Const(values: [1.0]), "l": Label(input: "a"), "r": Round(input: "l")"#,
                &t.cache(),
                false,
            )
            .unwrap_err();
        assert_eq!(e.kind, GraphErrorKind::TypeMismatch);
        assert!(
            e.message
                .contains("needs a list of numbers but \"l\" (Label) produces a text"),
            "{}",
            e.message
        );
        let e = t
            .build(r#""a": Cnst(values: [1.0])"#, &t.cache(), false)
            .unwrap_err();
        assert_eq!(e.kind, GraphErrorKind::UnknownKind);
        assert_eq!(e.help.as_deref(), Some("did you mean `Const`?"));
    }

    #[test]
    fn locked_builds_write_nothing_and_report_changes() {
        let t = Bench::new();
        let cache = t.cache();
        let r = t.build(CHAIN, &cache, true).unwrap();
        assert!(r.would_change());
        assert_eq!(r.outputs[0].status, OutputStatus::WouldChange);
        assert!(!t.dir.path().join("out/s.txt").exists());
        t.build(CHAIN, &cache, false).unwrap();
        let r = t.build(CHAIN, &cache, true).unwrap();
        assert!(!r.would_change());
        let r = t
            .build(&CHAIN.replace("10.0", "11.0"), &cache, true)
            .unwrap();
        assert!(r.would_change());
        let out = std::fs::read_to_string(t.dir.path().join("out/s.txt")).unwrap();
        assert_eq!(out, "11\n22\n");
    }

    #[test]
    fn shards_share_the_patches_and_the_final_build_computes_none() {
        use crate::graph::node::Shard;
        let t = Bench::new();
        let cache = t.cache();
        let nodes = r#""a": Const(values: [1.0, 2.0, 3.0, 4.0, 5.0]),
            "b": Const(values: [1.0, 1.0, 1.0, 1.0, 1.0]), "s": Sum(a: "a", b: "b"),
            "r": Round(input: "s"), "out": Sink(input: "r", path: "s.txt")"#;
        let path = t.dir.path().join("g.ron");
        let g = parse::<Toy>(&path, &format!("Graph(format: 1, nodes: {{ {nodes} }})")).unwrap();
        assert_eq!(crate::graph::shards::shard_rounds(&g).unwrap(), 1);
        let mut computed = Vec::new();
        for index in 0..2 {
            let opts = BuildOptions {
                shard: Some(Shard { index, count: 2 }),
                ..t.opts(false)
            };
            let r = build(&g, &cache, &opts, &|_| {}).unwrap();
            let s = r.nodes.iter().find(|n| n.id == "s").unwrap();
            computed.push(s.patches.unwrap().computed);
            // Each shard makes its own patches and leaves the sum to the
            // final build (no later patch-wise work needs it).
            assert_eq!(s.status, Status::Deferred);
            assert_eq!(status(&r, "out"), Status::Skipped);
            assert!(r.outputs.is_empty());
            assert!(!t.dir.path().join("out/s.txt").exists());
        }
        computed.sort();
        assert_eq!(computed, [2, 3]);
        let r = t.build(nodes, &cache, false).unwrap();
        let s = r.nodes.iter().find(|n| n.id == "s").unwrap();
        assert_eq!(s.status, Status::Computed);
        assert_eq!(s.patches.map(|p| (p.computed, p.cached)), Some((0, 5)));
        assert_eq!(r.outputs[0].status, OutputStatus::Written);
        let out = std::fs::read_to_string(t.dir.path().join("out/s.txt")).unwrap();
        assert_eq!(out, "2\n3\n4\n5\n6\n");
        let progress = crate::graph::shards::shard_progress(&g, &cache);
        assert_eq!(progress.len(), 2);
        assert_eq!(progress.iter().map(|p| p.done).sum::<usize>(), 5);
    }

    /// What a shared store was asked for: the values read (not entries),
    /// the entries asked for one by one (`get` of `ac/…`), and the batches
    /// (`get_many`).
    #[derive(Default)]
    struct Asked {
        values_read: usize,
        one_by_one: Vec<String>,
        batches: Vec<Vec<String>>,
    }

    /// A shared store that notes what it is asked for.
    struct Watched(crate::io::store::DirStore, std::sync::Arc<Mutex<Asked>>);

    impl Watched {
        fn read(&self, name: &str, alone: bool) -> Result<Option<Vec<u8>>> {
            let got = self.0.get(name)?;
            let mut asked = self.1.lock().unwrap();
            if got.is_some() && name.starts_with("cas/") {
                asked.values_read += 1;
            }
            if alone && name.starts_with("ac/") {
                asked.one_by_one.push(name.to_string());
            }
            Ok(got)
        }
    }

    impl crate::io::store::Store for Watched {
        fn get(&self, name: &str) -> Result<Option<Vec<u8>>> {
            self.read(name, true)
        }
        fn get_many(&self, names: &[String]) -> Vec<Result<Option<Vec<u8>>>> {
            self.1.lock().unwrap().batches.push(names.to_vec());
            names.iter().map(|n| self.read(n, false)).collect()
        }
        fn exists(&self, name: &str) -> Result<bool> {
            self.0.exists(name)
        }
        fn put_new(&self, name: &str, bytes: &[u8]) -> Result<crate::io::store::Put> {
            self.0.put_new(name, bytes)
        }
        fn put(&self, name: &str, bytes: &[u8]) -> Result<()> {
            self.0.put(name, bytes)
        }
        fn remove(&self, name: &str) -> Result<()> {
            self.0.remove(name)
        }
        fn list(&self, dir: &str, prefix: &str) -> Result<Vec<String>> {
            self.0.list(dir, prefix)
        }
    }

    /// A cache on the shared store in `dir/shared`, watched, with no local
    /// tier (a process of its own: every value it reads is the store's).
    fn watched(dir: &Path) -> (Cache<Val>, std::sync::Arc<Mutex<Asked>>) {
        let asked = std::sync::Arc::new(Mutex::new(Asked::default()));
        let shared = crate::io::store::DirStore::open(dir.join("shared"));
        let cache = Cache::with_remote(None, Box::new(Watched(shared, asked.clone())), 1 << 20);
        (cache, asked)
    }

    #[test]
    fn a_shard_asks_about_its_own_patches_at_once() {
        use crate::graph::node::Shard;
        let t = Bench::new();
        let nodes = r#""a": Const(values: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
            "b": Const(values: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]), "s": Sum(a: "a", b: "b"),
            "out": Sink(input: "s", path: "s.txt")"#;
        let path = t.dir.path().join("g.ron");
        let g = parse::<Toy>(&path, &format!("Graph(format: 1, nodes: {{ {nodes} }})")).unwrap();
        let opts = BuildOptions {
            shard: Some(Shard { index: 0, count: 2 }),
            ..t.opts(false)
        };
        // Each run a process of its own with no local tier.
        let run = || {
            let (cache, asked) = watched(t.dir.path());
            let r = build(&g, &cache, &opts, &|_| {}).unwrap();
            let s = r.nodes.iter().find(|n| n.id == "s").unwrap();
            let p = s.patches.unwrap();
            let asked = std::mem::take(&mut *asked.lock().unwrap());
            (p.computed, p.cached_own, asked)
        };
        for (computed, found) in [(3, 0), (0, 3)] {
            // The shard's 3 patches, asked about in one batch and not one by
            // one (the entries asked for one by one are the whole values').
            let (c, f, asked) = run();
            assert_eq!((c, f), (computed, found));
            assert_eq!(asked.batches.len(), 1);
            assert_eq!(asked.batches[0].len(), 3);
            assert!(
                asked.batches[0]
                    .iter()
                    .all(|n| !asked.one_by_one.contains(n))
            );
        }
    }

    #[test]
    fn a_stage_is_kept_whole_and_later_rounds_read_none_of_its_patches() {
        use crate::graph::node::Shard;
        let t = Bench::new();
        // Each build a process of its own, with no local tier: every value
        // it reads comes from the shared store, and is counted.
        let values_read = |asked: &Mutex<Asked>| asked.lock().unwrap().values_read;
        let nodes = r#""a": Const(values: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]),
            "b": Const(values: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]),
            "r": Ring(a: "a", b: "b"), "out": Sink(input: "r", path: "r.txt")"#;
        let path = t.dir.path().join("g.ron");
        let g = parse::<Toy>(&path, &format!("Graph(format: 1, nodes: {{ {nodes} }})")).unwrap();
        assert_eq!(crate::graph::shards::shard_rounds(&g).unwrap(), 2);
        let mut computed = [0; 2];
        for round in 0..2 {
            for (index, made) in computed.iter_mut().enumerate() {
                let opts = BuildOptions {
                    shard: Some(Shard { index, count: 2 }),
                    ..t.opts(false)
                };
                let (cache, asked) = watched(t.dir.path());
                let r = build(&g, &cache, &opts, &|_| {}).unwrap();
                let ring = r.nodes.iter().find(|n| n.id == "r").unwrap();
                assert_eq!(
                    ring.status,
                    Status::Deferred,
                    "round {round}, shard {index}"
                );
                let p = ring.patches.unwrap();
                *made += p.computed;
                if round == 1 {
                    // The first stage is found whole: its 8 patches count
                    // as found, and none of them is read; the values read
                    // are a, b and the stage.
                    assert_eq!(p.computed + p.cached + p.deferred, 16);
                    assert_eq!(values_read(&asked), 3, "shard {index}");
                }
            }
        }
        // Each shard made its 4 patches of each stage, once.
        assert_eq!(computed, [8, 8]);
        let (cache, asked) = watched(t.dir.path());
        let r = build(&g, &cache, &t.opts(false), &|_| {}).unwrap();
        let ring = r.nodes.iter().find(|n| n.id == "r").unwrap();
        assert_eq!(ring.status, Status::Computed);
        assert_eq!(ring.patches.map(|p| (p.computed, p.cached)), Some((0, 16)));
        // a, b, the stage and the 8 second-stage patches.
        assert_eq!(values_read(&asked), 11);
        let out = std::fs::read_to_string(t.dir.path().join("out/r.txt")).unwrap();
        assert_eq!(out, "5\n7\n9\n11\n13\n15\n17\n11\n");
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let t = Bench::new();
        let path = t.dir.path().join("g.ron");
        let g = parse::<Toy>(&path, &format!("Graph(format: 1, nodes: {{ {CHAIN} }})")).unwrap();
        let digests = |jobs| {
            let opts = BuildOptions {
                jobs: Some(jobs),
                ..t.opts(true)
            };
            let r = build(&g, &Cache::new(None, 1 << 20), &opts, &|_| {}).unwrap();
            r.nodes.iter().map(|n| n.digest.clone()).collect::<Vec<_>>()
        };
        assert_eq!(digests(1), digests(3));
    }
}
