//! The graph file format (documented in `docs/graph-format.md`):
//!
//! ```ron
//! Graph(
//!     format: 1,
//!     models: { "fine": "models/srtm-90m" },
//!     nodes: {
//!         "dem":   Load(path: "inputs/N36W112.tif"),
//!         "small": Resample(input: "dem", cell_size: 540.0),
//!         "out":   Export(input: "small", path: "small.tif"),
//!     },
//! )
//! ```
//!
//! Parsing is serde + `ron` (with implicit `Some`), which reports syntax and
//! shape errors with a position; a small scanner of the same text finds where
//! each node and field is, so errors found later (a missing input, a type
//! mismatch, a cycle) point at the right place too.

use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::Deserialize;

use super::error::{GraphError, GraphErrorKind, did_you_mean, offset_of};
use super::node::NodeKind;

/// The graph format version this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// Where a node is in the graph file.
#[derive(Debug, Clone, Default)]
pub struct NodeLoc {
    /// The node's name (the quoted key).
    pub key: Range<usize>,
    /// The node's kind identifier.
    pub kind: Range<usize>,
    /// The whole value, `Kind(` to its closing `)`.
    pub value: Range<usize>,
    /// Each field's value.
    pub fields: HashMap<String, Range<usize>>,
}

/// A parsed graph file.
#[derive(Debug, Clone)]
pub struct Graph<N> {
    pub path: PathBuf,
    /// The directory `Load` paths are relative to.
    pub dir: PathBuf,
    pub source: Arc<str>,
    pub format: u32,
    pub models: BTreeMap<String, String>,
    pub nodes: BTreeMap<String, N>,
    pub locations: HashMap<String, NodeLoc>,
}

#[derive(Deserialize)]
#[serde(rename = "Graph", deny_unknown_fields)]
#[serde(bound = "N: NodeKind")]
struct File<N> {
    format: u32,
    #[serde(default)]
    models: BTreeMap<String, String>,
    nodes: BTreeMap<String, N>,
}

impl<N> Graph<N> {
    /// An error at `span` of this graph's file.
    pub fn error(
        &self,
        kind: GraphErrorKind,
        span: Option<Range<usize>>,
        message: impl Into<String>,
    ) -> GraphError {
        GraphError {
            kind,
            file: self.path.clone(),
            source_text: self.source.clone(),
            span,
            message: message.into(),
            help: None,
        }
    }

    /// The span of a node's field value, else of its name.
    pub fn field_span(&self, node: &str, field: &str) -> Option<Range<usize>> {
        let loc = self.locations.get(node)?;
        loc.fields
            .get(field)
            .cloned()
            .or_else(|| Some(loc.key.clone()))
    }

    pub fn node_span(&self, node: &str) -> Option<Range<usize>> {
        self.locations.get(node).map(|l| l.key.clone())
    }
}

/// Reads and parses a graph file.
pub fn load<N: NodeKind>(path: &Path) -> Result<Graph<N>, GraphError> {
    let source = std::fs::read_to_string(path).map_err(|e| GraphError {
        kind: GraphErrorKind::Io,
        file: path.to_path_buf(),
        source_text: Arc::from(""),
        span: None,
        message: format!("cannot read the graph: {e}"),
        help: None,
    })?;
    parse(path, &source)
}

/// Parses graph text; `path` names it in errors and anchors relative paths.
pub fn parse<N: NodeKind>(path: &Path, source: &str) -> Result<Graph<N>, GraphError> {
    let text: Arc<str> = Arc::from(source);
    let err =
        |kind, span: Option<Range<usize>>, message: String, help: Option<String>| GraphError {
            kind,
            file: path.to_path_buf(),
            source_text: text.clone(),
            span,
            message,
            help,
        };
    // A node kind is a newtype variant of its kind's struct, written
    // `Kind(field: …)` (unwrapped) as if it were a struct variant.
    let options = ron::Options::default().with_default_extension(
        ron::extensions::Extensions::IMPLICIT_SOME
            | ron::extensions::Extensions::UNWRAP_VARIANT_NEWTYPES,
    );
    let scan = scan(source);

    // Syntax first, then the version, then the shape of every node.
    let value: ron::Value = options.from_str(source).map_err(|e| {
        let at = offset_of(source, e.span.start.line, e.span.start.col);
        err(
            GraphErrorKind::Syntax,
            Some(at..at + 1),
            format!("syntax error: {}", e.code),
            None,
        )
    })?;
    let format = match &value {
        ron::Value::Map(m) => m
            .iter()
            .find(|(k, _)| matches!(k, ron::Value::String(s) if s == "format"))
            .map(|(_, v)| v.clone()),
        _ => None,
    };
    match format {
        Some(ron::Value::Number(n)) if n.into_f64() == FORMAT_VERSION as f64 => {}
        Some(v) => {
            return Err(err(
                GraphErrorKind::Version,
                scan.format.clone(),
                format!("graph format {v:?} is not supported by this styledem"),
                Some(format!("this version reads format {FORMAT_VERSION}")),
            ));
        }
        None => {
            return Err(err(
                GraphErrorKind::MissingField,
                Some(0..source.len().min(1)),
                "the graph has no `format:` field".into(),
                Some(format!(
                    "start the graph with `Graph(format: {FORMAT_VERSION}, nodes: {{ … }})`"
                )),
            ));
        }
    }
    if let Some((id, span)) = &scan.duplicate {
        return Err(err(
            GraphErrorKind::Shape,
            Some(span.clone()),
            format!("node {id:?} is defined twice"),
            None,
        ));
    }
    let file: File<N> = options.from_str(source).map_err(|e| {
        let at = offset_of(source, e.span.start.line, e.span.start.col);
        let end = offset_of(source, e.span.end.line, e.span.end.col).max(at + 1);
        let span = Some(at..end);
        use ron::error::Error as E;
        match &e.code {
            E::NoSuchEnumVariant {
                expected, found, ..
            } => {
                let help = did_you_mean(found, expected)
                    .map(|s| format!("did you mean `{s}`?"))
                    .or_else(|| Some(format!("node kinds are {}", N::kinds().join(", "))));
                err(
                    GraphErrorKind::UnknownKind,
                    span,
                    format!("unknown node kind `{found}`"),
                    help,
                )
            }
            E::NoSuchStructField {
                expected,
                found,
                outer,
            } => {
                let help = did_you_mean(found, expected)
                    .map(|s| format!("did you mean `{s}`?"))
                    .or_else(|| Some(format!("its fields are {}", expected.join(", "))));
                let of = outer
                    .as_deref()
                    .map(|o| format!(" of {o}"))
                    .unwrap_or_default();
                err(
                    GraphErrorKind::UnknownField,
                    span,
                    format!("unknown field `{found}`{of}"),
                    help,
                )
            }
            E::MissingStructField { field, outer } => {
                let of = outer
                    .as_deref()
                    .map(|o| format!(" {o}"))
                    .unwrap_or_default();
                err(
                    GraphErrorKind::MissingField,
                    span,
                    format!("missing field `{field}` in{of}"),
                    None,
                )
            }
            other => err(GraphErrorKind::Shape, span, other.to_string(), None),
        }
    })?;
    let dir = path
        .parent()
        .map(|p| {
            if p.as_os_str().is_empty() {
                Path::new(".")
            } else {
                p
            }
        })
        .unwrap_or(Path::new("."))
        .to_path_buf();
    // A node's `model` may name an entry of `models:`; it then means that
    // entry's directory (relative to the graph file, like any model path).
    let mut nodes = file.nodes;
    for node in nodes.values_mut() {
        for m in node.models_mut() {
            if let Some(dir) = file.models.get(m.as_str()) {
                *m = dir.clone();
            }
        }
    }
    Ok(Graph {
        path: path.to_path_buf(),
        dir,
        source: text,
        format: file.format,
        models: file.models,
        nodes,
        locations: scan.nodes,
    })
}

/// What the scanner finds in the text.
#[derive(Default)]
struct Scan {
    format: Option<Range<usize>>,
    nodes: HashMap<String, NodeLoc>,
    duplicate: Option<(String, Range<usize>)>,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) enum Tok {
    Str(String),
    Ident(String),
    Open(char),
    Close(char),
    Colon,
    Comma,
    Other,
}

pub(super) fn tokenize(s: &str) -> Vec<(Tok, Range<usize>)> {
    let b = s.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        let start = i;
        match c {
            b' ' | b'\t' | b'\n' | b'\r' => i += 1,
            b'/' if b.get(i + 1) == Some(&b'/') => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'/' if b.get(i + 1) == Some(&b'*') => {
                i += 2;
                while i + 1 < b.len() && !(b[i] == b'*' && b[i + 1] == b'/') {
                    i += 1;
                }
                i += 2;
            }
            b'"' => {
                i += 1;
                let mut v = String::new();
                while i < b.len() && b[i] != b'"' {
                    if b[i] == b'\\' {
                        i += 1;
                    }
                    if i < b.len() {
                        let ch = s[i..].chars().next().unwrap_or(' ');
                        v.push(ch);
                        i += ch.len_utf8();
                    }
                }
                i += 1;
                out.push((Tok::Str(v), start..i.min(b.len())));
            }
            b'(' | b'[' | b'{' => {
                i += 1;
                out.push((Tok::Open(c as char), start..i));
            }
            b')' | b']' | b'}' => {
                i += 1;
                out.push((Tok::Close(c as char), start..i));
            }
            b':' => {
                i += 1;
                out.push((Tok::Colon, start..i));
            }
            b',' => {
                i += 1;
                out.push((Tok::Comma, start..i));
            }
            c if c.is_ascii_alphabetic() || c == b'_' => {
                while i < b.len() && (b[i].is_ascii_alphanumeric() || b[i] == b'_') {
                    i += 1;
                }
                out.push((Tok::Ident(s[start..i].to_string()), start..i));
            }
            _ => {
                let ch = s[i..].chars().next().map_or(1, |c| c.len_utf8());
                i += ch;
                while i < b.len() && !b" \t\r\n,:()[]{}\"/".contains(&b[i]) {
                    i += 1;
                }
                out.push((Tok::Other, start..i));
            }
        }
    }
    out
}

/// Finds `format:`'s value and each node's name, kind and field values.
fn scan(source: &str) -> Scan {
    let toks = tokenize(source);
    let mut scan = Scan::default();
    let mut depth = 0usize;
    let mut i = 0;
    // The end of the value starting at token `i` (exclusive token index).
    let value_end = |mut j: usize| {
        let mut d = 0i64;
        while j < toks.len() {
            match toks[j].0 {
                Tok::Open(_) => d += 1,
                Tok::Close(_) if d == 0 => break,
                Tok::Close(_) => d -= 1,
                Tok::Comma if d == 0 => break,
                _ => {}
            }
            j += 1;
        }
        j
    };
    while i < toks.len() {
        match &toks[i].0 {
            Tok::Open(_) => depth += 1,
            Tok::Close(_) => depth = depth.saturating_sub(1),
            Tok::Ident(name)
                if depth == 1 && toks.get(i + 1).map(|t| &t.0) == Some(&Tok::Colon) =>
            {
                if name == "format" {
                    if let Some((_, r)) = toks.get(i + 2) {
                        scan.format = Some(r.clone());
                    }
                } else if name == "nodes" && toks.get(i + 2).map(|t| &t.0) == Some(&Tok::Open('{'))
                {
                    let end = value_end(i + 2);
                    let mut j = i + 3;
                    while j < end {
                        if let (Tok::Str(id), Some(Tok::Colon)) =
                            (&toks[j].0, toks.get(j + 1).map(|t| &t.0))
                        {
                            let mut loc = NodeLoc {
                                key: toks[j].1.clone(),
                                ..Default::default()
                            };
                            let vend = value_end(j + 2);
                            if let Some((Tok::Ident(_), r)) = toks.get(j + 2) {
                                loc.kind = r.clone();
                                if vend > j + 2 {
                                    loc.value = r.start..toks[vend - 1].1.end;
                                }
                                // Fields inside Kind( … ) at depth 1 of its parens.
                                let mut k = j + 4;
                                while k < vend {
                                    if let (Tok::Ident(f), Some(Tok::Colon)) =
                                        (&toks[k].0, toks.get(k + 1).map(|t| &t.0))
                                    {
                                        let fe = value_end(k + 2);
                                        if fe > k + 2 {
                                            let span = toks[k + 2].1.start..toks[fe - 1].1.end;
                                            loc.fields.insert(f.clone(), span);
                                        }
                                        k = fe;
                                    } else {
                                        k += 1;
                                    }
                                }
                            }
                            if scan.nodes.contains_key(id) && scan.duplicate.is_none() {
                                scan.duplicate = Some((id.clone(), loc.key.clone()));
                            }
                            scan.nodes.entry(id.clone()).or_insert(loc);
                            j = vend;
                        }
                        j += 1;
                    }
                }
            }
            _ => {}
        }
        i += 1;
    }
    scan
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: &str = r#"// a comment
Graph(
    format: 1,
    nodes: {
        "dem": Load(path: "in.tif"),
        "small": Resample(input: "dem", cell_size: 540.0),
        "out": Export(input: "small", path: "small.tif"),
    },
)
"#;

    #[test]
    fn parses_and_locates_nodes() {
        let g = parse::<crate::nodes::Node>(Path::new("g.ron"), G).unwrap();
        assert_eq!(g.nodes.len(), 3);
        let s = g.field_span("small", "input").unwrap();
        assert_eq!(&G[s], "\"dem\"");
        let s = g.field_span("small", "cell_size").unwrap();
        assert_eq!(&G[s], "540.0");
        assert_eq!(&G[g.locations["out"].kind.clone()], "Export");
    }

    #[test]
    fn errors_name_line_column_and_suggest() {
        let bad = G.replace("Resample(", "Resampel(");
        let e = parse::<crate::nodes::Node>(Path::new("g.ron"), &bad).unwrap_err();
        assert_eq!(e.kind, GraphErrorKind::UnknownKind);
        assert_eq!(e.line_col().map(|l| l.0), Some(6));
        assert!(e.to_string().contains("did you mean `Resample`"), "{e}");
        let bad = G.replace("cell_size:", "cell_sise:");
        let e = parse::<crate::nodes::Node>(Path::new("g.ron"), &bad).unwrap_err();
        assert_eq!(e.kind, GraphErrorKind::UnknownField);
        assert!(e.to_string().contains("did you mean `cell_size`"), "{e}");
        let bad = G.replace("format: 1", "format: 7");
        let e = parse::<crate::nodes::Node>(Path::new("g.ron"), &bad).unwrap_err();
        assert_eq!(e.kind, GraphErrorKind::Version);
        assert_eq!(e.line_col(), Some((3, 13)));
        let bad = G.replace("Load(path: \"in.tif\")", "Load()");
        assert_eq!(
            parse::<crate::nodes::Node>(Path::new("g.ron"), &bad)
                .unwrap_err()
                .kind,
            GraphErrorKind::MissingField
        );
        let bad = G
            .replace("),\n    },", ")\n    },")
            .replace("\"small\": Resample", "\"small\" Resample");
        assert_eq!(
            parse::<crate::nodes::Node>(Path::new("g.ron"), &bad)
                .unwrap_err()
                .kind,
            GraphErrorKind::Syntax
        );
    }
}
