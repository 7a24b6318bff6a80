//! Agreement with the peers geomorphologists use, on real DEMs: complete
//! breaching with RichDEM's `BreachDepressions` (Lindsay 2016), the volume
//! removed within 1 %; flow routing with RichDEM and pysheds; the `Erode`
//! node with fastscapelib. Needs Python with `richdem` (PyPI `richdem2`),
//! `pysheds`, `fastscapelib` and numpy, which `.ci/test` installs; each test
//! skips without its package outside CI.

use crate::common;

use std::process::Command;

use styledem::terrain::hydrology::breach_depressions;
use styledem::terrain::to_square_cells;

const SCRIPT: &str = r#"
import sys, numpy as np, richdem as rd
w, h = int(sys.argv[2]), int(sys.argv[3])
a = np.fromfile(sys.argv[1], dtype='<f4').reshape(h, w)
dem = rd.rdarray(a.copy(), no_data=-3.0e38)
b = rd.BreachDepressions(dem)
d = np.asarray(dem, dtype=np.float64) - np.asarray(b, dtype=np.float64)
print("VOLUME", repr(float(d[d > 0].sum())))
"#;

/// Whether Python can import `modules` (which `.ci/test` installs with
/// `pip install {pip}`); CI must have them, elsewhere the test skips.
fn have_python(modules: &str, pip: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok || !common::in_ci(),
        "CI must have {modules} (pip install {pip})"
    );
    if !ok {
        eprintln!("skipping: Python {modules} is not installed (pip install {pip})");
    }
    ok
}

/// The top-left `size`² window of a corpus tile, in square cells, voids
/// filled.
fn real_window(dem: &std::path::Path, tile: &str, size: usize) -> styledem::Heightfield {
    let hf = styledem::io::read(&dem.join(format!("srtm3/{tile}.tif"))).unwrap();
    let mut hf = to_square_cells(&hf, None).unwrap();
    styledem::terrain::fill_voids(&mut hf).unwrap();
    hf.crop(0, 0, hf.width().min(size), hf.height().min(size))
        .unwrap()
}

/// Writes `v` as little-endian f32, the layout the scripts read.
fn write_f32(path: &std::path::Path, v: &[f32]) {
    let bytes: Vec<u8> = v.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

fn have_richdem() -> bool {
    have_python("richdem, numpy", "richdem2 numpy")
}

#[test]
fn breaching_volume_matches_richdem_within_one_percent() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    if !have_richdem() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for tile in ["N28E083", "N52E018", "N44W110"] {
        let hf = real_window(&dem, tile, 700);
        let raw = dir.path().join(format!("{tile}.f32"));
        write_f32(&raw, hf.data());
        let text = common::run_ok(
            Command::new("python3")
                .args(["-c", SCRIPT])
                .arg(&raw)
                .args([hf.width().to_string(), hf.height().to_string()]),
        );
        let theirs: f64 = text
            .lines()
            .find_map(|l| l.split("VOLUME ").nth(1))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or_else(|| panic!("no volume in {text}"));
        let (dx, dy) = hf.ground_cell_size();
        let (_, ours) = breach_depressions(&hf);
        let ours = ours.volume_m3 / (dx * dy);
        assert!(theirs > 0.0);
        let ratio = ours / theirs;
        assert!(
            (ratio - 1.0).abs() < 0.01,
            "{tile}: ours {ours}, RichDEM {theirs}, ratio {ratio}"
        );
    }
}

const FLOW_SCRIPT: &str = r#"
import sys, numpy as np, richdem as rd
np.in1d = getattr(np, "in1d", np.isin)  # pysheds 0.5 on numpy 2
from pysheds.grid import Grid
from pysheds.view import Raster, ViewFinder
from affine import Affine
w, h = int(sys.argv[3]), int(sys.argv[4])
a = np.fromfile(sys.argv[1], dtype='<f4').reshape(h, w)
ours = np.fromfile(sys.argv[2], dtype='<f4').reshape(h, w)
dem = rd.rdarray(a.copy(), no_data=-3.0e38)
rd.FillDepressions(dem, epsilon=True, in_place=True)
np.asarray(dem, dtype='<f4').tofile(sys.argv[5])
# Our depression-resolved surface, ringed by a moat so that pysheds, like
# us, lets every edge cell drain off the grid.
p = np.pad(ours.astype(np.float64), 1, constant_values=float(ours.min()) - 1e6)
r = Raster(p, viewfinder=ViewFinder(affine=Affine(1, 0, 0, 0, -1, 0), shape=p.shape, nodata=np.nan))
g = Grid.from_raster(r)
fdir = g.flowdir(r, routing='d8', nodata_out=np.int64(0), flats=-1, pits=-2)
acc = g.accumulation(fdir, routing='d8')
np.asarray(acc, dtype='<f4')[1:-1, 1:-1].tofile(sys.argv[6])
"#;

fn have_pysheds() -> bool {
    have_python("pysheds, richdem, numpy", "pysheds richdem2 numpy")
}

fn read_f32(path: &std::path::Path) -> Vec<f32> {
    std::fs::read(path)
        .unwrap()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// The flow routing of the drainage stage and of `eval-sr`'s drainage
/// figures agrees with peers on real DEMs: its depression-resolved surface
/// with RichDEM's `FillDepressions(epsilon=True)` (the same levels, up to the
/// ε increments of flats), and its D8 steepest-descent drainage areas on that
/// surface with pysheds' `flowdir` + `accumulation`.
#[test]
fn flow_routing_matches_richdem_and_pysheds() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    if !have_richdem() || !have_pysheds() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for tile in ["N28E083", "N52E018", "N44W110"] {
        let hf = real_window(&dem, tile, 500);
        let (w, h) = (hf.width(), hf.height());
        let r = styledem::terrain::drainage::route(hf.data(), w, h);
        let path = |name: &str| dir.path().join(format!("{tile}-{name}.f32"));
        write_f32(&path("dem"), hf.data());
        write_f32(&path("ours"), &r.filled);
        common::run_ok(
            Command::new("python3")
                .args(["-c", FLOW_SCRIPT])
                .arg(path("dem"))
                .arg(path("ours"))
                .args([w.to_string(), h.to_string()])
                .arg(path("filled"))
                .arg(path("acc")),
        );
        let filled = read_f32(&path("filled"));
        let acc = read_f32(&path("acc"));
        assert_eq!((filled.len(), acc.len()), (w * h, w * h));
        let level = r
            .filled
            .iter()
            .zip(&filled)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        let same = r
            .area
            .iter()
            .zip(&acc)
            .filter(|(a, b)| (**a - **b as f64).abs() < 0.5)
            .count() as f64
            / (w * h) as f64;
        let (mut big, mut big_same) = (0, 0);
        for (a, b) in r.area.iter().zip(&acc) {
            if *b >= 1000.0 {
                big += 1;
                big_same += usize::from((a / *b as f64 - 1.0).abs() < 0.01);
            }
        }
        let big_share = big_same as f64 / big.max(1) as f64;
        eprintln!(
            "{tile}: fill levels within {level} m; same area on {same:.5} of cells, \
             {big_share:.5} of the {big} with A ≥ 1000"
        );
        assert!(level < 0.01, "{tile}: {level}");
        assert!(same > 0.999, "{tile}: {same}");
        assert!(big_share > 0.999, "{tile}: {big_share}");
    }
}

/// Builds `graph` (whose `in` node is the input and `out` its Erode, both
/// exported) with the CLI in `dir`; returns the input and the eroded heights.
fn build_erode(
    dir: &std::path::Path,
    graph: &str,
) -> (styledem::Heightfield, styledem::Heightfield) {
    let g = dir.join("erode.ron");
    std::fs::write(&g, graph).unwrap();
    common::run_ok(
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .arg("build")
            .arg(&g),
    );
    (
        styledem::io::read(&dir.join("in.tif")).unwrap(),
        styledem::io::read(&dir.join("out.tif")).unwrap(),
    )
}

/// `Erode` and fastscapelib (`tests/tools/fastscape_erode.py`: its
/// examples' loop of SingleFlowRouter + MSTSinkResolver, SPLEroder and
/// DiffusionADIEroder on a grid with fixed-value edges) on the same grid,
/// parameters and 100 steps, on a real crop (the example data) and on a
/// sketch: heights within 0.1 % of the input's relief everywhere.
#[test]
fn erode_agrees_with_fastscapelib() {
    if !have_python("fastscapelib, numpy", "fastscapelib numpy") {
        return;
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let crop = root.join("graphs/data/N36W114-crop.tif");
    let real = |k: f64, n: f64| {
        format!(
            r#"Graph(format: 1, nodes: {{
    "dem": Load(path: "{}"),
    "filled": FillVoids(input: "dem"),
    "square": Resample(input: "filled", cell_size: 90.0),
    "in": Crop(input: "square", x: 0, y: 0, width: 200, height: 160),
    "out": Erode(input: "in", k: {k:e}, m: 0.45, n: {n:.1}, diffusion: 0.05, dt: 1000.0, steps: 100),
    "a": Export(input: "in", path: "in.tif"),
    "b": Export(input: "out", path: "out.tif"),
}})"#,
            crop.display()
        )
    };
    let cases = [
        ("real crop, n = 1", real(2e-5, 1.0), [2e-5, 0.45, 1.0, 0.05, 0.0]),
        ("real crop, n = 2", real(1e-3, 2.0), [1e-3, 0.45, 2.0, 0.05, 0.0]),
        (
            "sketch with uplift",
            r#"Graph(format: 1, nodes: {
    "in": Sketch(width: 160, height: 128, cell_size: 90.0, base: 100.0, strokes: [
        Ridge(points: [(10.0, 100.0, 600.0), (60.0, 40.0, 1500.0), (150.0, 30.0, 900.0)], width: 4.0),
        Valley(points: [(5.0, 120.0, 120.0), (80.0, 90.0, 500.0)], width: 2.0),
        Peak(x: 60.0, y: 40.0, elevation: 1800.0, radius: 12.0),
        Basin(x: 120.0, y: 90.0, elevation: 150.0, radius: 8.0),
    ]),
    "out": Erode(input: "in", k: 4e-5, m: 0.5, n: 1.0, diffusion: 0.1, uplift: 0.001, dt: 1000.0, steps: 100),
    "a": Export(input: "in", path: "in.tif"),
    "b": Export(input: "out", path: "out.tif"),
})"#
            .to_string(),
            [4e-5, 0.5, 1.0, 0.1, 0.001],
        ),
    ];
    let script = root.join("tests/tools/fastscape_erode.py");
    for (name, graph, [k, m, n, d, u]) in cases {
        let dir = tempfile::tempdir().unwrap();
        let (input, ours) = build_erode(dir.path(), &graph);
        let (w, h) = (input.width(), input.height());
        write_f32(&dir.path().join("in.f32"), input.data());
        let theirs = dir.path().join("fs.f32");
        common::run_ok(
            Command::new("python3")
                .arg(&script)
                .args(["--input"])
                .arg(dir.path().join("in.f32"))
                .args(["--output"])
                .arg(&theirs)
                .args(["--width", &w.to_string(), "--height", &h.to_string()])
                .args(["--cell", &input.cell_size().to_string()])
                .args([
                    "--k",
                    &k.to_string(),
                    "--m",
                    &m.to_string(),
                    "--n",
                    &n.to_string(),
                ])
                .args(["--diffusion", &d.to_string(), "--uplift", &u.to_string()])
                .args(["--dt", "1000", "--steps", "100"]),
        );
        let theirs = read_f32(&theirs);
        let (lo, hi) = input
            .data()
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let relief = (hi - lo) as f64;
        let worst = ours
            .data()
            .iter()
            .zip(&theirs)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .fold(0.0, f64::max);
        let moved = input
            .data()
            .iter()
            .zip(&theirs)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "{name}: largest difference {worst:.4} m ({:.4} % of {relief:.0} m relief); fastscapelib moved cells by up to {moved:.1} m",
            100.0 * worst / relief
        );
        assert!(
            moved > 0.01 * relief,
            "{name}: the run changed too little to compare"
        );
        assert!(worst <= 1e-3 * relief, "{name}: {worst} m");
    }
}

/// Erode's threshold-slope collapse against Landlab's `ThresholdEroder`
/// (after D8 steepest-descent routing, every edge node a fixed base level)
/// on the same grid and steps, with no incision or diffusion: on a real
/// crop and on a steep sketch, heights within 0.1 % of the input's relief
/// in all but 0.5 % of the cells. Those are where the routers choose
/// differently among equal slopes, which the collapse makes common: it
/// leaves planes at exactly the threshold slope (on the real crop: none).
#[test]
fn threshold_slope_agrees_with_landlab() {
    if !have_python("landlab, numpy", "landlab numpy") {
        return;
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let crop = root.join("graphs/data/N36W114-crop.tif");
    let erode = |slope: f64| format!("k: 0.0, diffusion: 0.0, threshold_slope: {slope}, steps: 10");
    let cases = [
        (
            "real crop",
            0.08,
            format!(
                r#"Graph(format: 1, nodes: {{
    "dem": Load(path: "{}"),
    "filled": FillVoids(input: "dem"),
    "square": Resample(input: "filled", cell_size: 90.0),
    "in": Crop(input: "square", x: 0, y: 0, width: 200, height: 160),
    "out": Erode(input: "in", {}),
    "a": Export(input: "in", path: "in.tif"),
    "b": Export(input: "out", path: "out.tif"),
}})"#,
                crop.display(),
                erode(0.08)
            ),
        ),
        (
            "sketch",
            0.35,
            format!(
                r#"Graph(format: 1, nodes: {{
    "in": Sketch(width: 160, height: 128, cell_size: 90.0, base: 100.0, strokes: [
        Ridge(points: [(10.0, 100.0, 600.0), (60.0, 40.0, 2500.0), (150.0, 30.0, 900.0)], width: 3.0),
        Peak(x: 60.0, y: 40.0, elevation: 3000.0, radius: 6.0),
    ]),
    "out": Erode(input: "in", {}),
    "a": Export(input: "in", path: "in.tif"),
    "b": Export(input: "out", path: "out.tif"),
}})"#,
                erode(0.35)
            ),
        ),
    ];
    let script = root.join("tests/tools/landlab_erode.py");
    for (name, slope, graph) in cases {
        let dir = tempfile::tempdir().unwrap();
        let (input, ours) = build_erode(dir.path(), &graph);
        let (w, h) = (input.width(), input.height());
        write_f32(&dir.path().join("in.f32"), input.data());
        let theirs = dir.path().join("ll.f32");
        common::run_ok(
            Command::new("python3")
                .arg(&script)
                .args(["--input"])
                .arg(dir.path().join("in.f32"))
                .args(["--output"])
                .arg(&theirs)
                .args(["--width", &w.to_string(), "--height", &h.to_string()])
                .args(["--cell", &input.cell_size().to_string()])
                .args(["--threshold-slope", &slope.to_string(), "--steps", "10"]),
        );
        let theirs = read_f32(&theirs);
        let (lo, hi) = input
            .data()
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let relief = (hi - lo) as f64;
        let diff: Vec<f64> = ours
            .data()
            .iter()
            .zip(&theirs)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .collect();
        let lowered = input
            .data()
            .iter()
            .zip(&theirs)
            .filter(|(a, b)| *a - *b > 1e-3 * relief as f32)
            .count();
        let off = diff.iter().filter(|&&d| d > 1e-3 * relief).count();
        let worst = diff.iter().copied().fold(0.0, f64::max);
        eprintln!(
            "{name}: Landlab lowered {lowered} of {} cells by over 0.1 % of relief; {off} differ by over 0.1 % ({:.3} %), the largest by {worst:.2} m of {relief:.0} m",
            diff.len(),
            100.0 * off as f64 / diff.len() as f64
        );
        assert!(
            lowered > diff.len() / 50,
            "{name}: too little collapsed to compare"
        );
        assert!(off * 200 <= diff.len(), "{name}: {off} cells differ");
    }
}

/// pysheds' D8 accumulation, the grid ringed by a moat so that every edge
/// cell drains off it as in styledem: the peer of `Maps(layer:
/// FlowAccumulation)`. Writes the accumulation (cells) of its whole
/// pipeline on the raw DEM (`fill_pits`, `fill_depressions`,
/// `resolve_flats`, `flowdir`, `accumulation`) and pysheds' filled
/// surface, then its accumulation on styledem's depression-resolved
/// surface. (RichDEM's D8 is not
/// a peer here: it picks the neighbour of the largest drop, not of the
/// steepest slope, so diagonal moves win that styledem, pysheds, GDAL and
/// TauDEM give to the sides.)
const PYSHEDS_ACC: &str = r#"
import sys, numpy as np
np.in1d = getattr(np, "in1d", np.isin)  # pysheds 0.5 on numpy 2
from pysheds.grid import Grid
from pysheds.view import Raster, ViewFinder
from affine import Affine
w, h = int(sys.argv[2]), int(sys.argv[3])
def grid(a):
    p = np.pad(a.astype(np.float64), 1, constant_values=float(a.min()) - 1e6)
    r = Raster(p, viewfinder=ViewFinder(affine=Affine(1, 0, 0, 0, -1, 0), shape=p.shape, nodata=np.nan))
    return Grid.from_raster(r), r
def acc(g, surface):
    fdir = g.flowdir(surface, routing='d8', nodata_out=np.int64(0), flats=-1, pits=-2)
    return np.asarray(g.accumulation(fdir, routing='d8'), dtype='<f4')[1:-1, 1:-1]
a = np.fromfile(sys.argv[1], dtype='<f4').reshape(h, w)
g, r = grid(a)
filled = g.fill_depressions(g.fill_pits(r))
acc(g, g.resolve_flats(filled)).tofile(sys.argv[4])
np.asarray(filled, dtype='<f4')[1:-1, 1:-1].tofile(sys.argv[5])
ours = np.fromfile(sys.argv[6], dtype='<f4').reshape(h, w)
g, r = grid(ours)
acc(g, r).tofile(sys.argv[7])
"#;

/// `Maps(layer: FlowAccumulation)`, built through the CLI, against pysheds
/// on three real tiles (500² windows at 90 m), cell by cell. On the same
/// surface (the breached one `Maps` routes on: breaching is RichDEM's to 1 %
/// of volume, `breaching_volume_matches_richdem_within_one_percent`),
/// pysheds' D8 routing and accumulation agree within 1 % on at least 99.9 %
/// of the cells. With pysheds' own conditioning (filling, not breaching) the
/// figures are reported: the routes through depressions differ there by
/// construction (a filled lake drains by Garbrecht–Martz gradients across
/// its flat, a breached one by the channel cut through its barrier), and a
/// route leaving a lake by a neighbouring cell moves a large accumulation.
#[test]
fn maps_flow_accumulation_matches_pysheds_cell_by_cell() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    if !have_pysheds() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    for tile in ["N28E083", "N52E018", "N44W110"] {
        let hf = real_window(&dem, tile, 500);
        let (w, h) = (hf.width(), hf.height());
        let input = dir.path().join(format!("{tile}.tif"));
        styledem::io::write(&hf, &input, &Default::default()).unwrap();
        let g = dir.path().join(format!("{tile}.ron"));
        std::fs::write(
            &g,
            format!(
                r#"Graph(format: 1, nodes: {{
    "dem": Load(path: "{tile}.tif"),
    "flow": Maps(input: "dem", layer: FlowAccumulation),
    "e": Export(input: "flow", path: "{tile}-flow.tif"),
}})"#
            ),
        )
        .unwrap();
        common::run_ok(
            Command::new(env!("CARGO_BIN_EXE_styledem"))
                .arg("build")
                .arg(&g),
        );
        let ours = styledem::io::read(&dir.path().join(format!("{tile}-flow.tif"))).unwrap();
        let (dx, dy) = hf.ground_cell_size();
        let path = |name: &str| dir.path().join(format!("{tile}-{name}.f32"));
        write_f32(&path("dem"), hf.data());
        let surface = styledem::terrain::maps::flow_surface(&hf);
        write_f32(&path("surface"), &surface);
        common::run_ok(
            Command::new("python3")
                .args(["-c", PYSHEDS_ACC])
                .arg(path("dem"))
                .args([w.to_string(), h.to_string()])
                .arg(path("acc"))
                .arg(path("filled"))
                .arg(path("surface"))
                .arg(path("same")),
        );
        let (own, filled, same) = (
            read_f32(&path("acc")),
            read_f32(&path("filled")),
            read_f32(&path("same")),
        );
        let lake: Vec<bool> = filled.iter().zip(hf.data()).map(|(f, z)| f > z).collect();
        let close = |theirs: &[f32]| -> Vec<bool> {
            ours.data()
                .iter()
                .zip(theirs)
                .map(|(&a, &b)| {
                    let (a, b) = (a as f64 / (dx * dy), b as f64);
                    (a - b).abs() <= 0.01 * b.max(1.0)
                })
                .collect()
        };
        let share = |close: &[bool], pick: &dyn Fn(usize) -> bool| {
            let n = (0..w * h).filter(|&i| pick(i)).count();
            (0..w * h).filter(|&i| pick(i) && close[i]).count() as f64 / n.max(1) as f64
        };
        let (c_same, c_own) = (close(&same), close(&own));
        let on_same = share(&c_same, &|_| true);
        let big = share(&c_same, &|i| same[i] >= 1000.0);
        let (all, dry) = (share(&c_own, &|_| true), share(&c_own, &|i| !lake[i]));
        let lakes = lake.iter().filter(|&&l| l).count() as f64 / (w * h) as f64;
        eprintln!(
            "{tile}: on the same surface within 1 % of pysheds on {on_same:.5} of cells ({big:.5} of those draining ≥ 1000); \
             with pysheds' own conditioning on {all:.5} ({dry:.5} outside its filled depressions, {lakes:.4} of cells in them)"
        );
        assert!(on_same >= 0.999, "{tile}: {on_same}");
        assert!(big >= 0.999, "{tile}: {big}");
    }
}
