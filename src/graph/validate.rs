//! Validation of a parsed graph: parameters, inputs that name existing nodes
//! of the right value type, no cycles, and Export paths inside the output
//! directory. Returns the evaluation order.

use std::collections::HashMap;
use std::path::PathBuf;
use std::path::{Component, Path};

use petgraph::graph::{DiGraph, NodeIndex};

use super::error::{GraphError, GraphErrorKind, did_you_mean};
use super::format::Graph;
use super::node::{EngineValue, NodeKind, Ty};

/// Checks the graph; returns node names in a dependency order.
pub fn validate<N: NodeKind>(g: &Graph<N>) -> Result<Vec<String>, GraphError> {
    validate_typed(g).map(|(order, _)| order)
}

/// The inputs' types of every node, by name (from [`validate_typed`]).
pub type InputTypes<N> = HashMap<String, Vec<Ty<<<N as NodeKind>::Value as EngineValue>::Type>>>;

/// [`validate`], with every node's inputs' types.
pub fn validate_typed<N: NodeKind>(
    g: &Graph<N>,
) -> Result<(Vec<String>, InputTypes<N>), GraphError> {
    let names: Vec<&str> = g.nodes.keys().map(|s| s.as_str()).collect();
    for (id, node) in &g.nodes {
        if let Err((field, why)) = node.check() {
            return Err(g.error(
                GraphErrorKind::Parameter,
                g.field_span(id, field),
                format!("node {id:?} ({}): {why}", node.kind()),
            ));
        }
        for input in node.inputs() {
            if !g.nodes.contains_key(input.node) {
                let mut e = g.error(
                    GraphErrorKind::MissingInput,
                    g.field_span(id, input.field),
                    format!(
                        "node {id:?} ({}): its {} names {:?}, which is not a node of this graph",
                        node.kind(),
                        input.field,
                        input.node
                    ),
                );
                e.help = did_you_mean(input.node, &names).map(|s| format!("did you mean {s:?}?"));
                return Err(e);
            }
        }
    }
    let mut dag: DiGraph<&str, ()> = DiGraph::new();
    let idx: HashMap<&str, NodeIndex> = names.iter().map(|n| (*n, dag.add_node(*n))).collect();
    for (id, node) in &g.nodes {
        for input in node.inputs() {
            dag.add_edge(idx[input.node], idx[id.as_str()], ());
        }
    }
    // Kosaraju: iterative (Tarjan's recursion overflowed the stack on a
    // chain of 100,000 nodes).
    for scc in petgraph::algo::kosaraju_scc(&dag) {
        let self_loop = scc.len() == 1 && dag.contains_edge(scc[0], scc[0]);
        if scc.len() > 1 || self_loop {
            let mut on: Vec<&str> = scc.iter().map(|i| dag[*i]).collect();
            on.sort();
            return Err(g.error(
                GraphErrorKind::Cycle,
                g.node_span(on[0]),
                format!(
                    "these nodes depend on each other in a cycle: {}",
                    on.join(", ")
                ),
            ));
        }
    }
    let order = petgraph::algo::toposort(&dag, None).map_err(|c| {
        g.error(
            GraphErrorKind::Cycle,
            g.node_span(dag[c.node_id()]),
            "cycle",
        )
    })?;
    let order: Vec<String> = order.into_iter().map(|i| dag[i].to_string()).collect();
    // Types, in dependency order: each input must be of a type it accepts,
    // and latents must stay within one model.
    let mut types: HashMap<&str, Ty<<N::Value as EngineValue>::Type>> = HashMap::new();
    let mut inputs_of: InputTypes<N> = HashMap::new();
    for id in &order {
        let node = &g.nodes[id];
        let mut input_types = Vec::new();
        for input in node.inputs() {
            let src = &g.nodes[input.node];
            let ty = types[input.node].clone();
            if !input.accepts.contains(&ty.kind) {
                let wants: Vec<String> = input.accepts.iter().map(|t| t.to_string()).collect();
                return Err(g.error(
                    GraphErrorKind::TypeMismatch,
                    g.field_span(id, input.field),
                    format!(
                        "node {id:?} ({}): its {} needs a {} but {:?} ({}) produces a {}",
                        node.kind(),
                        input.field,
                        wants.join(" or a "),
                        input.node,
                        src.kind(),
                        ty.kind
                    ),
                ));
            }
            input_types.push(ty);
        }
        let ty = node
            .output_type(&g.dir, &input_types)
            .map_err(|(field, why)| {
                g.error(
                    GraphErrorKind::TypeMismatch,
                    g.field_span(id, field),
                    format!("node {id:?} ({}): {why}", node.kind()),
                )
            })?;
        types.insert(id.as_str(), ty);
        inputs_of.insert(id.clone(), input_types);
    }
    Ok((order, inputs_of))
}

/// Refuses Export (and preview) paths that leave the output directory, unless allowed.
pub fn check_export_paths<N: NodeKind>(
    g: &Graph<N>,
    allow_outside: bool,
) -> Result<(), GraphError> {
    let mut seen: HashMap<String, &str> = HashMap::new();
    for (id, node) in &g.nodes {
        for super::node::Output { field, path: p } in node.outputs() {
            let escapes = Path::new(p).components().any(|c| {
                matches!(
                    c,
                    Component::ParentDir | Component::RootDir | Component::Prefix(_)
                )
            });
            if escapes && !allow_outside {
                let mut e = g.error(
                    GraphErrorKind::ExportPath,
                    g.field_span(id, field),
                    format!(
                        "node {id:?} ({}): {p:?} is outside the output directory",
                        node.kind()
                    ),
                );
                e.help = Some(
                    "export paths are relative to --out; pass --allow-outside-out to permit this"
                        .into(),
                );
                return Err(e);
            }
            // "o.tif", "./o.tif" and "a//o.tif"-style spellings of one file.
            let key: std::path::PathBuf = Path::new(p)
                .components()
                .filter(|c| !matches!(c, Component::CurDir))
                .collect();
            if let Some(other) = seen.insert(key.display().to_string(), id) {
                return Err(g.error(
                    GraphErrorKind::ExportPath,
                    g.field_span(id, field),
                    format!(
                        "node {id:?} ({}) writes {p:?}, which node {other:?} writes too",
                        node.kind()
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Checks where the exports land on disk, under `out_dir`: no export may
/// overwrite the graph file or a file the graph reads (a Load input, an
/// image, a model's weights), and, unless `allow_outside`, none may leave
/// `out_dir` through a symbolic link inside it.
pub fn check_export_targets<N: NodeKind>(
    g: &Graph<N>,
    out_dir: &Path,
    allow_outside: bool,
) -> Result<(), GraphError> {
    let canonical = |p: &Path| std::fs::canonicalize(p).ok();
    let mut reads: Vec<PathBuf> = canonical(&g.path).into_iter().collect();
    for node in g.nodes.values() {
        reads.extend(node.files(&g.dir).iter().filter_map(|f| canonical(f)));
    }
    let out = canonical(out_dir);
    for (id, node) in &g.nodes {
        for super::node::Output { field, path: p } in node.outputs() {
            let target = out_dir.join(p);
            if let Some(t) = canonical(&target)
                && reads.contains(&t)
            {
                return Err(g.error(
                    GraphErrorKind::ExportPath,
                    g.field_span(id, field),
                    format!(
                        "node {id:?} ({}) would overwrite {}, which the graph reads",
                        node.kind(),
                        target.display()
                    ),
                ));
            }
            // The deepest directory of the target that exists, resolved.
            let Some(out) = &out else { continue };
            if allow_outside {
                continue;
            }
            let mut dir = target.parent();
            while let Some(d) = dir {
                if let Some(real) = canonical(d) {
                    if !real.starts_with(out) {
                        let mut e = g.error(
                            GraphErrorKind::ExportPath,
                            g.field_span(id, field),
                            format!(
                                "node {id:?} ({}): {p:?} leads outside the output directory \
                                 (through the link {})",
                                node.kind(),
                                d.display()
                            ),
                        );
                        e.help = Some("pass --allow-outside-out to permit this".into());
                        return Err(e);
                    }
                    break;
                }
                dir = d.parent();
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod export_tests {
    use super::*;

    fn graph(dir: &Path, nodes: &str) -> Graph<crate::nodes::Node> {
        let p = dir.join("g.ron");
        let text = format!("Graph(format: 1, nodes: {{ {nodes} }})");
        std::fs::write(&p, &text).unwrap();
        super::super::format::parse(&p, &text).unwrap()
    }

    #[test]
    fn a_long_chain_validates_without_recursion() {
        // Tarjan's recursive SCC overflowed the stack at 100,000 nodes.
        let mut text = String::from("Graph(format: 1, nodes: { \"n0\": Load(path: \"in.tif\"),");
        for i in 1..50_000 {
            text += &format!(" \"n{i}\": FillVoids(input: \"n{}\"),", i - 1);
        }
        text += " })";
        let g: Graph<crate::nodes::Node> =
            super::super::format::parse(Path::new("chain.ron"), &text).unwrap();
        let order = std::thread::Builder::new()
            .stack_size(1 << 20)
            .spawn(move || validate(&g).map(|o| o.len()))
            .unwrap()
            .join()
            .expect("no stack overflow");
        assert_eq!(order.unwrap(), 50_000);
    }

    #[test]
    fn exports_may_not_overwrite_inputs_or_leave_through_links() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        std::fs::write(d.join("in.tif"), b"x").unwrap();
        let load = r#""a": Load(path: "in.tif"),"#;
        let g = graph(
            d,
            &format!(r#"{load} "o": Export(input: "a", path: "in.tif")"#),
        );
        let e = check_export_targets(&g, d, false).unwrap_err();
        assert!(e.message.contains("which the graph reads"), "{}", e.message);
        let g = graph(
            d,
            &format!(r#"{load} "o": Export(input: "a", path: "x.tif", metrics: "g.ron")"#),
        );
        assert!(check_export_targets(&g, d, false).is_err());
        // The same file spelled two ways.
        let g = graph(
            d,
            &format!(
                r#"{load} "o": Export(input: "a", path: "o.tif"), "p": Export(input: "a", path: "./o.tif")"#
            ),
        );
        assert!(check_export_paths(&g, false).is_err());
        // A directory link inside the output directory that leads out of it.
        let elsewhere = tempfile::tempdir().unwrap();
        std::os::unix::fs::symlink(elsewhere.path(), d.join("link")).unwrap();
        let g = graph(
            d,
            &format!(r#"{load} "o": Export(input: "a", path: "link/x.tif")"#),
        );
        let e = check_export_targets(&g, d, false).unwrap_err();
        assert!(
            e.message.contains("outside the output directory"),
            "{}",
            e.message
        );
        assert!(check_export_targets(&g, d, true).is_ok());
        let g = graph(
            d,
            &format!(r#"{load} "o": Export(input: "a", path: "sub/x.tif")"#),
        );
        assert!(check_export_targets(&g, d, false).is_ok());
    }
}
