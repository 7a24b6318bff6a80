//! The layering of `src/` (ARCHITECTURE.md, "Layers"): each module may use
//! the modules of lower layers only. Reads every source file, skipping
//! comments and `#[cfg(test)]` modules, and finds the `crate::…` and
//! `super::…` paths that leave the file's layer.

use std::collections::BTreeSet;
use std::path::Path;

/// Lowest first; a module may use its own layer and those before it.
const LAYERS: &[&[&str]] = &[
    &[
        "error",
        "heightfield",
        "digest",
        "progress",
        "safetensors_file",
    ],
    &["terrain"],
    &["io"],
    &["nets"],
    &["pipeline"],
    &["graph"],
    &["nodes"],
    &["dataset", "realism", "serve"],
];

/// Uses that break the layering today, each to be removed (none since the
/// engine became generic over a node trait). The test fails when one is
/// added and also when one listed here is gone, so that the list only
/// shrinks.
const KNOWN: &[(&str, &str)] = &[];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// The top-level module a file under `src/` belongs to.
fn module_of(rel: &Path) -> String {
    let first = rel
        .components()
        .next()
        .unwrap()
        .as_os_str()
        .to_string_lossy();
    first.trim_end_matches(".rs").to_string()
}

/// The code of a file without comments and without its test module.
fn code(text: &str) -> String {
    let text = match text.find("#[cfg(test)]") {
        Some(i) => &text[..i],
        None => text,
    };
    text.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The module names a path starts with: `x` of `x::…`, or each of a
/// `{x::…, y, …}` group.
fn names(rest: &str) -> Vec<String> {
    let ident = |s: &str| -> String {
        s.trim_start()
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    match rest.strip_prefix('{') {
        None => vec![ident(rest)],
        Some(group) => {
            let (mut depth, mut end) = (1, group.len());
            for (i, c) in group.char_indices() {
                depth += match c {
                    '{' => 1,
                    '}' => -1,
                    _ => 0,
                };
                if depth == 0 {
                    end = i;
                    break;
                }
            }
            // Items at the group's own level only.
            let mut out = Vec::new();
            let mut depth = 0;
            let mut start = 0;
            let body = &group[..end];
            for (i, c) in body.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        out.push(ident(&body[start..i]));
                        start = i + 1;
                    }
                    _ => {}
                }
            }
            out.push(ident(&body[start..]));
            out
        }
    }
}

#[test]
fn names_are_read_from_paths_and_groups() {
    assert_eq!(names("graph::Value;"), ["graph"]);
    assert_eq!(
        names("{graph::{Value, Digest}, nodes, terrain::x};"),
        ["graph", "nodes", "terrain"]
    );
}

#[test]
fn no_layer_uses_a_higher_one() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut found: BTreeSet<(String, String, String)> = BTreeSet::new();
    let mut stack = vec![src.clone()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            if p.extension().is_none_or(|x| x != "rs") {
                continue;
            }
            let rel = p.strip_prefix(&src).unwrap();
            let from = module_of(rel);
            if from == "lib" || from == "main" || from == "cli" {
                continue;
            }
            let from_layer = layer(&from).unwrap_or_else(|| {
                panic!(
                    "src/{}: module {from:?} is in no layer of LAYERS",
                    rel.display()
                )
            });
            let text = code(&std::fs::read_to_string(&p).unwrap());
            // `crate::x`, and `super::x` from a top-level module's file.
            let nested = rel.components().count() > 1;
            for (pat, applies) in [("crate::", true), ("super::", !nested)] {
                if !applies {
                    continue;
                }
                for (i, _) in text.match_indices(pat) {
                    for name in names(&text[i + pat.len()..]) {
                        let Some(to_layer) = layer(&name) else {
                            continue;
                        };
                        if to_layer > from_layer {
                            found.insert((from.clone(), name, rel.display().to_string()));
                        }
                    }
                }
            }
        }
    }
    let pairs: BTreeSet<(&str, &str)> = found
        .iter()
        .map(|(a, b, _)| (a.as_str(), b.as_str()))
        .collect();
    let new: Vec<_> = found
        .iter()
        .filter(|(a, b, _)| !KNOWN.contains(&(a.as_str(), b.as_str())))
        .collect();
    assert!(
        new.is_empty(),
        "lower layers use higher ones (module → module, file): {new:?}"
    );
    for k in KNOWN {
        assert!(
            pairs.contains(k),
            "{k:?} no longer happens: remove it from KNOWN"
        );
    }
}
