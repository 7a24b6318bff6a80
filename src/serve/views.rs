//! What the page shows and edits, taken from one build: the views (every
//! Export of a heightfield, shrunk for the browser), the nodes a stroke can be
//! painted into (MaskBlend, vector Sketch) with the views that show them, the
//! parameters that get sliders, and how a stroke drawn on a view maps into a
//! node's cells.

use std::collections::{BTreeMap, HashMap, HashSet};

use serde_json::{Value as Json, json};

use crate::graph::NodeKind;
use crate::graph::edit::Edit;
use crate::heightfield::{Crs, Heightfield};
use crate::nodes::Node;
use crate::nodes::{BuildReport, Graph, Value};

/// The longest side of a view sent to the page, in cells.
pub const MAX_VIEW_SIDE: usize = 512;
/// The most points one stroke may have.
const MAX_POINTS: usize = 512;

/// Where a grid lies: its top-left corner and size in map units, north up.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Frame {
    crs: Option<Crs>,
    x0: f64,
    y0: f64,
    /// Map units per cell, east and south (dy negative for north-up grids).
    dx: f64,
    dy: f64,
}

impl Frame {
    fn of(hf: &Heightfield) -> Option<Frame> {
        let g = hf.georef().filter(|g| g.is_north_up())?;
        let t = g.transform;
        (t[1] != 0.0 && t[5] != 0.0).then_some(Frame {
            crs: g.crs,
            x0: t[0],
            y0: t[3],
            dx: t[1],
            dy: t[5],
        })
    }
}

/// One exported heightfield as the page gets it.
#[derive(Debug, Clone)]
pub struct View {
    pub name: String,
    /// The node the Export writes.
    pub input: String,
    pub width: usize,
    pub height: usize,
    /// Heights, row-major north up, `width`×`height` (NaN: void).
    pub heights: Vec<f32>,
    full: (usize, usize),
    /// Metres per view cell.
    cell_size: f64,
    range: (f32, f32),
    digest: String,
    frame: Option<Frame>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Brush,
    Sketch,
}

#[derive(Debug, Clone)]
struct Editable {
    kind: Kind,
    width: usize,
    height: usize,
    frame: Option<Frame>,
    strokes: usize,
    range: (f32, f32),
    views: Vec<String>,
}

#[derive(Debug, Clone)]
struct Param {
    node: String,
    field: &'static str,
    value: Option<f64>,
    min: f64,
    max: f64,
    step: f64,
    integer: bool,
}

/// The views, paintable nodes and parameters of one build.
#[derive(Debug, Clone, Default)]
pub struct ViewSet {
    views: BTreeMap<String, View>,
    editable: BTreeMap<String, Editable>,
    params: Vec<Param>,
}

fn range(hf: &Heightfield) -> (f32, f32) {
    let (lo, hi) = hf
        .data()
        .iter()
        .filter(|v| v.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    if lo <= hi { (lo, hi) } else { (0.0, 0.0) }
}

fn shrink(hf: &Heightfield) -> Heightfield {
    let (w, h) = (hf.width(), hf.height());
    let side = w.max(h);
    if side <= MAX_VIEW_SIDE {
        return hf.clone();
    }
    let s = MAX_VIEW_SIDE as f64 / side as f64;
    let (tw, th) = (
        ((w as f64 * s).round() as usize).max(1),
        ((h as f64 * s).round() as usize).max(1),
    );
    crate::terrain::resample_to_size(hf, tw, th).unwrap_or_else(|_| hf.clone())
}

/// The parameters that get a slider: (field, min, max, step, integer).
const PARAMS: &[(&str, f64, f64, f64, bool)] = &[
    ("seed", 0.0, 9999.0, 1.0, true),
    ("noise_seed", 0.0, 9999.0, 1.0, true),
    ("level", 0.0, 13.0, 1.0, true),
    ("alpha", 0.0, 1.0, 0.01, false),
    ("truncation", 0.0, 1.5, 0.05, false),
    ("drainage", 0.0, 2.0, 0.05, false),
    ("feather", 0.0, 32.0, 1.0, true),
];

impl ViewSet {
    /// The views of `report`, a build of `graph`.
    pub fn of_build(graph: &Graph, report: &BuildReport) -> ViewSet {
        let hf = |id: &str| match report.values.get(id).map(|v| v.as_ref()) {
            Some(Value::Heightfield(h)) => Some(h),
            _ => None,
        };
        let mut set = ViewSet::default();
        for (id, node) in &graph.nodes {
            if let Node::Export(crate::nodes::export::Export { input, .. }) = node
                && let Some(h) = hf(input)
            {
                let small = shrink(h);
                set.views.insert(
                    id.clone(),
                    View {
                        name: id.clone(),
                        input: input.clone(),
                        width: small.width(),
                        height: small.height(),
                        full: (h.width(), h.height()),
                        cell_size: h.cell_size() * h.width() as f64 / small.width() as f64,
                        range: range(h),
                        digest: report
                            .nodes
                            .iter()
                            .find(|n| &n.id == input)
                            .map(|n| n.digest.clone())
                            .unwrap_or_default(),
                        frame: Frame::of(h),
                        heights: small.into_data(),
                    },
                );
            }
        }
        // Which nodes each node feeds, to find the views downstream of a node.
        let mut feeds: HashMap<&str, Vec<&str>> = HashMap::new();
        for (id, node) in &graph.nodes {
            for i in node.inputs() {
                feeds.entry(i.node).or_default().push(id);
            }
        }
        let downstream = |from: &str| {
            let mut seen = HashSet::from([from.to_string()]);
            let mut todo = vec![from];
            while let Some(n) = todo.pop() {
                for &c in feeds.get(n).map_or(&[][..], |v| v.as_slice()) {
                    if seen.insert(c.to_string()) {
                        todo.push(c);
                    }
                }
            }
            seen
        };
        for (id, node) in &graph.nodes {
            let (kind, strokes) = match node {
                Node::MaskBlend(m) => (Kind::Brush, m.strokes.len()),
                Node::Sketch(s) if s.image.is_none() => (Kind::Sketch, s.strokes.len()),
                _ => continue,
            };
            let Some(h) = hf(id) else { continue };
            let frame = Frame::of(h);
            let below = downstream(id);
            let views = set
                .views
                .values()
                .filter(|v| below.contains(&v.input) && covers(frame, h, v))
                .map(|v| v.name.clone())
                .collect();
            set.editable.insert(
                id.clone(),
                Editable {
                    kind,
                    width: h.width(),
                    height: h.height(),
                    frame,
                    strokes,
                    range: range(h),
                    views,
                },
            );
        }
        for (id, node) in &graph.nodes {
            let fields = serde_json::to_value(node)
                .ok()
                .and_then(|v| v.as_object()?.values().next()?.as_object().cloned())
                .unwrap_or_default();
            for &(field, min, max, step, integer) in PARAMS {
                let Some(v) = fields.get(field) else { continue };
                // `level` matters only with a style to mix in.
                if field == "level" && fields.get("style").is_some_and(|s| s.is_null()) {
                    continue;
                }
                set.params.push(Param {
                    node: id.clone(),
                    field,
                    value: v.as_f64(),
                    min,
                    max,
                    step,
                    integer,
                });
            }
        }
        set
    }

    pub fn get(&self, name: &str) -> Option<&View> {
        self.views.get(name)
    }

    pub fn views_json(&self) -> Json {
        Json::Array(
            self.views
                .values()
                .map(|v| {
                    json!({
                        "name": v.name, "input": v.input,
                        "width": v.width, "height": v.height,
                        "full_width": v.full.0, "full_height": v.full.1,
                        "cell_size": v.cell_size,
                        "min": v.range.0, "max": v.range.1,
                        "digest": v.digest,
                    })
                })
                .collect(),
        )
    }

    pub fn editable_json(&self) -> Json {
        Json::Array(
            self.editable
                .iter()
                .map(|(id, e)| {
                    let (kind, tools) = match e.kind {
                        Kind::Brush => ("MaskBlend", vec!["circle", "polyline"]),
                        Kind::Sketch => ("Sketch", vec!["ridge", "valley", "peak", "basin"]),
                    };
                    json!({
                        "node": id, "kind": kind, "tools": tools,
                        "width": e.width, "height": e.height,
                        "strokes": e.strokes, "views": e.views,
                        "min": e.range.0, "max": e.range.1,
                    })
                })
                .collect(),
        )
    }

    pub fn params_json(&self) -> Json {
        Json::Array(
            self.params
                .iter()
                .map(|p| {
                    json!({
                        "node": p.node, "field": p.field, "value": p.value,
                        "min": p.min, "max": p.max, "step": p.step, "integer": p.integer,
                    })
                })
                .collect(),
        )
    }

    /// The edit that adds a stroke drawn on `view` (points and radius in the
    /// view's normalised coordinates) to `node`.
    #[allow(clippy::too_many_arguments)]
    pub fn stroke_edit(
        &self,
        node: &str,
        view: &str,
        tool: &str,
        points: &[(f64, f64)],
        radius: f64,
        falloff: f64,
        elevation: f64,
    ) -> Result<Edit, String> {
        let e = self
            .editable
            .get(node)
            .ok_or_else(|| format!("node {node:?} takes no strokes"))?;
        if !e.views.iter().any(|v| v == view) {
            return Err(format!("view {view:?} does not show node {node:?}"));
        }
        let v = &self.views[view];
        if points.is_empty() || points.len() > MAX_POINTS {
            return Err(format!("a stroke has 1 to {MAX_POINTS} points"));
        }
        // (Ranges hold no NaN, so these also refuse non-finite values.)
        let near = |x: f64| (-1.0..=2.0).contains(&x);
        let points_ok = points.iter().all(|&(x, y)| near(x) && near(y));
        let sizes_ok = radius > 0.0 && radius <= 1.0 && (0.0..=1.0).contains(&falloff);
        if !(points_ok && sizes_ok && elevation.abs() < 1e5) {
            return Err("stroke values out of range".into());
        }
        // View (normalised) → map → node cells; without a common frame, the
        // view and the node share their extent.
        let common = match (v.frame, e.frame) {
            (Some(a), Some(b)) if a.crs == b.crs => Some((a, b)),
            _ => None,
        };
        let to_cells = |(x, y): (f64, f64)| match common {
            Some((a, b)) => {
                let (mx, my) = (
                    a.x0 + x * a.dx * v.full.0 as f64,
                    a.y0 + y * a.dy * v.full.1 as f64,
                );
                ((mx - b.x0) / b.dx, (my - b.y0) / b.dy)
            }
            None => (x * e.width as f64, y * e.height as f64),
        };
        let scale = match common {
            Some((a, b)) => (a.dx * v.full.0 as f64 / b.dx).abs(),
            None => e.width as f64,
        };
        let (r, f) = (radius * scale, falloff * scale);
        // Points closer than half a cell to the previous one add nothing.
        let mut cells: Vec<(f64, f64)> = Vec::new();
        for p in points.iter().map(|&p| to_cells(p)) {
            if cells
                .last()
                .is_none_or(|q| (p.0 - q.0).hypot(p.1 - q.1) >= 0.5)
            {
                cells.push(p);
            }
        }
        let (x, y) = cells[0];
        let item = match (e.kind, tool) {
            (Kind::Brush, "circle") => {
                format!("Circle(x: {x:.1}, y: {y:.1}, radius: {r:.1}, falloff: {f:.1})")
            }
            (Kind::Brush, "polyline") => format!(
                "Polyline(points: [{}], radius: {r:.1}, falloff: {f:.1})",
                cells
                    .iter()
                    .map(|(x, y)| format!("({x:.1}, {y:.1})"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            (Kind::Sketch, "ridge" | "valley") => format!(
                "{}(points: [{}], width: {:.1})",
                if tool == "ridge" { "Ridge" } else { "Valley" },
                cells
                    .iter()
                    .map(|(x, y)| format!("({x:.1}, {y:.1}, {elevation:.1})"))
                    .collect::<Vec<_>>()
                    .join(", "),
                (2.0 * r).max(1.0)
            ),
            (Kind::Sketch, "peak" | "basin") => format!(
                "{}(x: {x:.1}, y: {y:.1}, elevation: {elevation:.1}, radius: {:.1})",
                if tool == "peak" { "Peak" } else { "Basin" },
                r.max(1.0)
            ),
            _ => return Err(format!("node {node:?} has no tool {tool:?}")),
        };
        Ok(Edit::Append {
            node: node.to_string(),
            field: "strokes".into(),
            item,
        })
    }

    /// The edit that sets a slider's parameter.
    pub fn param_edit(&self, node: &str, field: &str, value: f64) -> Result<Edit, String> {
        let p = self
            .params
            .iter()
            .find(|p| p.node == node && p.field == field)
            .ok_or_else(|| format!("node {node:?} has no slider {field:?}"))?;
        if !(value.is_finite() && (p.min..=p.max).contains(&value)) {
            return Err(format!(
                "{field} of node {node:?} takes {} to {}",
                p.min, p.max
            ));
        }
        let text = if p.integer {
            format!("{}", value.round() as u64)
        } else {
            format!("{value:?}")
        };
        Ok(Edit::Set {
            node: node.to_string(),
            field: field.to_string(),
            value: text,
        })
    }
}

/// Whether view `v` shows the grid of `h` (framed by `frame`): their map
/// extents overlap over half the view, or, without a common frame, they
/// have the same shape.
fn covers(frame: Option<Frame>, h: &Heightfield, v: &View) -> bool {
    match (frame, v.frame) {
        (Some(a), Some(b)) if a.crs == b.crs => {
            let span = |x0: f64, d: f64, n: usize| {
                let x1 = x0 + d * n as f64;
                (x0.min(x1), x0.max(x1))
            };
            let (ax, bx) = (span(a.x0, a.dx, h.width()), span(b.x0, b.dx, v.full.0));
            let (ay, by) = (span(a.y0, a.dy, h.height()), span(b.y0, b.dy, v.full.1));
            let overlap = (ax.1.min(bx.1) - ax.0.max(bx.0)).max(0.0)
                * (ay.1.min(by.1) - ay.0.max(by.0)).max(0.0);
            overlap > 0.5 * (bx.1 - bx.0) * (by.1 - by.0)
        }
        _ => {
            let ra = h.width() as f64 / h.height() as f64;
            let rb = v.full.0 as f64 / v.full.1 as f64;
            (ra / rb - 1.0).abs() < 0.05
        }
    }
}
