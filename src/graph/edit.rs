//! Textual edits of a graph file, for tools that write into it (the live
//! page's brush strokes and sliders, the Blender add-on's controls).
//!
//! An edit replaces one field's value, or appends one item to a list field,
//! inside the node's own span; every byte outside that place (comments,
//! layout, the other nodes) is kept. The result is parsed again and refused
//! unless it parses, every other node and the models are unchanged, and the
//! edited node is still the same kind.

use std::ops::Range;
use std::path::Path;

use super::error::{GraphError, GraphErrorKind};
use super::format::{Graph, Tok, parse, tokenize};
use super::node::NodeKind;

/// One change to a node of a graph file; values and items are RON text.
#[derive(Debug, Clone, PartialEq)]
pub enum Edit {
    /// Appends `item` to the list field `field` of `node` (the field is
    /// added, as a one-item list, when the node does not have it).
    Append {
        node: String,
        field: String,
        item: String,
    },
    /// Sets `field` of `node` to `value` (added when absent).
    Set {
        node: String,
        field: String,
        value: String,
    },
}

impl Edit {
    fn node(&self) -> &str {
        match self {
            Edit::Append { node, .. } | Edit::Set { node, .. } => node,
        }
    }
}

/// The text of the graph `source` (read from `path`) with `edit` applied.
pub fn apply<N: NodeKind>(path: &Path, source: &str, edit: &Edit) -> Result<String, GraphError> {
    apply_to(&parse::<N>(path, source)?, edit).map(|(new, _)| new)
}

/// `edit` applied to the parsed graph `g`: the new text, and its parse.
fn apply_to<N: NodeKind>(g: &Graph<N>, edit: &Edit) -> Result<(String, Graph<N>), GraphError> {
    let (path, source) = (g.path.as_path(), &*g.source);
    let id = edit.node();
    let refuse = |span: Option<Range<usize>>, message: String| {
        g.error(GraphErrorKind::Parameter, span, message)
    };
    let Some(loc) = g.locations.get(id).filter(|l| !l.value.is_empty()) else {
        return Err(refuse(None, format!("the graph has no node {id:?}")));
    };
    let new = match edit {
        Edit::Set { field, value, .. } => match loc.fields.get(field.as_str()) {
            Some(span) => splice(source, span.clone(), value),
            None => add_item(source, loc.value.clone(), &format!("{field}: {value}")),
        },
        Edit::Append { field, item, .. } => match loc.fields.get(field.as_str()) {
            Some(span) => {
                let text = &source[span.clone()];
                if !(text.starts_with('[') && text.ends_with(']')) {
                    return Err(refuse(
                        Some(span.clone()),
                        format!("field `{field}` of node {id:?} is not a list"),
                    ));
                }
                add_item(source, span.clone(), item)
            }
            None => add_item(source, loc.value.clone(), &format!("{field}: [{item}]")),
        },
    };
    let edited = parse(path, &new).map_err(|mut e| {
        e.message = format!(
            "the edit of node {id:?} would break the graph: {}",
            e.message
        );
        e
    })?;
    let others_kept = edited.models == g.models
        && edited.nodes.len() == g.nodes.len()
        && g.nodes
            .iter()
            .all(|(k, n)| k == id || edited.nodes.get(k) == Some(n));
    let same_kind = edited.nodes.get(id).map(|n| n.kind()) == g.nodes.get(id).map(|n| n.kind());
    if !(others_kept && same_kind) {
        return Err(refuse(
            g.node_span(id),
            format!("the edit of node {id:?} would change other nodes"),
        ));
    }
    Ok((new, edited))
}

/// Applies `edit` to the graph file at `path` as it is on disk now, and
/// writes the result atomically, once it parses and validates.
pub fn apply_to_file<N: NodeKind>(path: &Path, edit: &Edit) -> Result<(), GraphError> {
    let g = super::format::load::<N>(path)?;
    let (new, edited) = apply_to(&g, edit)?;
    super::validate::validate(&edited)?;
    crate::io::write_atomic(path, |w| {
        std::io::Write::write_all(w, new.as_bytes()).map_err(|e| crate::Error::io(path, e))
    })
    .map_err(|e| {
        g.error(
            GraphErrorKind::Io,
            None,
            format!("cannot write the graph: {e}"),
        )
    })
}

fn splice(source: &str, span: Range<usize>, with: &str) -> String {
    let mut s = String::with_capacity(source.len() + with.len());
    s.push_str(&source[..span.start]);
    s.push_str(with);
    s.push_str(&source[span.end..]);
    s
}

/// Inserts `item` as the last entry of the bracketed `span` (a list
/// `[ … ]` or a node `Kind( … )`), in its layout: on a line of its own with
/// the last entry's indentation when the entries are one a line, after a
/// comma and a space when they share a line.
fn add_item(source: &str, span: Range<usize>, item: &str) -> String {
    let toks = tokenize(&source[span.clone()]);
    let at = |r: &Range<usize>| span.start + r.start..span.start + r.end;
    // The tokens before the closing bracket, comments skipped.
    let Some(close) = toks.len().checked_sub(1) else {
        return source.to_string();
    };
    let open = toks
        .iter()
        .position(|(t, _)| matches!(t, Tok::Open(_)))
        .unwrap_or(0);
    let last = &toks[close - 1];
    if close - 1 <= open {
        // Empty: `[]` or `Kind()`.
        let pos = at(&toks[open].1).end;
        return splice(source, pos..pos, item);
    }
    let last_span = at(&last.1);
    let open_end = at(&toks[open].1).end;
    let multiline = source[open_end..last_span.end].contains('\n');
    if multiline {
        let line_start = source[..last_span.start].rfind('\n').map_or(0, |i| i + 1);
        let indent: String = source[line_start..]
            .chars()
            .take_while(|c| *c == ' ' || *c == '\t')
            .collect();
        // After a line comment that ends the last entry's line, so that it
        // stays with that entry.
        let line_end = source[last_span.end..]
            .find('\n')
            .map_or(source.len(), |i| last_span.end + i);
        let rest = source[last_span.end..line_end].trim();
        let pos = if rest.is_empty() || rest.starts_with("//") && line_end <= span.end {
            line_end
        } else {
            last_span.end
        };
        if last.0 == Tok::Comma {
            splice(source, pos..pos, &format!("\n{indent}{item},"))
        } else {
            let with_comma = splice(source, last_span.end..last_span.end, ",");
            splice(&with_comma, pos + 1..pos + 1, &format!("\n{indent}{item}"))
        }
    } else if last.0 == Tok::Comma {
        splice(source, last_span.end..last_span.end, &format!(" {item}"))
    } else {
        splice(source, last_span.end..last_span.end, &format!(", {item}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nodes::Node;

    const G: &str = r#"// a comment that stays
Graph(
    format: 1,
    nodes: {
        "a":   Load(path: "in.tif"),
        "b":   Resample(input: "a", cell_size: 540.0),
        "m":   MaskBlend(
            a: "a",
            b: "b", // keep me
        ),
        "one": MaskBlend(a: "a", b: "b", strokes: [Circle(x: 1.0, y: 2.0, radius: 3.0)]),
        "out": Export(input: "m", path: "x.tif"),
    },
)
"#;

    fn strokes(src: &str, id: &str) -> usize {
        match &parse::<Node>(Path::new("g.ron"), src).unwrap().nodes[id] {
            Node::MaskBlend(m) => m.strokes.len(),
            _ => panic!("not a MaskBlend"),
        }
    }

    #[test]
    fn appends_in_the_layout_and_keeps_the_rest() {
        let item = "Circle(x: 5.0, y: 6.0, radius: 2.0, falloff: 1.0)";
        let edit = |node: &str| Edit::Append {
            node: node.into(),
            field: "strokes".into(),
            item: item.into(),
        };
        let once = apply::<Node>(Path::new("g.ron"), G, &edit("m")).unwrap();
        assert!(
            once.contains("            b: \"b\", // keep me\n            strokes: [Circle(x: 5.0")
        );
        assert!(once.starts_with("// a comment that stays\n"));
        assert_eq!(strokes(&once, "m"), 1);
        let twice = apply::<Node>(Path::new("g.ron"), &once, &edit("m")).unwrap();
        assert_eq!(strokes(&twice, "m"), 2);
        let inline = apply::<Node>(Path::new("g.ron"), G, &edit("one")).unwrap();
        assert!(inline.contains("radius: 3.0), Circle(x: 5.0"), "{inline}");
        assert_eq!(strokes(&inline, "one"), 2);
        // Everything outside the node's span is byte for byte the same.
        let (start, end) = (G.find("\"m\":").unwrap(), G.find("\"one\":").unwrap());
        assert_eq!(&once[..start], &G[..start]);
        assert_eq!(&once[once.find("\"one\":").unwrap()..], &G[end..]);
    }

    #[test]
    fn sets_a_field_and_refuses_bad_edits() {
        let set = |node: &str, field: &str, value: &str| Edit::Set {
            node: node.into(),
            field: field.into(),
            value: value.into(),
        };
        let s = apply::<Node>(Path::new("g.ron"), G, &set("b", "cell_size", "270.0")).unwrap();
        assert!(s.contains("Resample(input: \"a\", cell_size: 270.0)"));
        let s = apply::<Node>(Path::new("g.ron"), G, &set("m", "feather", "4")).unwrap();
        assert!(
            s.contains("// keep me\n            feather: 4,\n        ),"),
            "{s}"
        );
        for bad in [
            set("nope", "cell_size", "1.0"),
            set("b", "cell_size", "\"x\""),
            // A value that would smuggle in another node.
            set(
                "b",
                "cell_size",
                "1.0), \"evil\": Load(path: \"/etc/passwd\"",
            ),
            Edit::Append {
                node: "b".into(),
                field: "input".into(),
                item: "1".into(),
            },
        ] {
            assert!(
                apply::<Node>(Path::new("g.ron"), G, &bad).is_err(),
                "{bad:?}"
            );
        }
    }
}
