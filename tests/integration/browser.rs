//! `styledem watch --serve` end to end: the live page in a real headless
//! Chromium (Debian's `chromium`, driven by puppeteer-core from npm; both
//! installed by `.ci/test`), and the server's refusals over plain HTTP.
//! Without Chromium or puppeteer-core the page test says so and skips,
//! except in CI.

use crate::common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use serde_json::Value;

/// A style-brush graph on the shipped 540 m model: the Annapurna crop with a
/// smoothed copy painted in by `edited`'s strokes, then regenerated patch by
/// patch by SuperResolve (so a stroke recomputes only the patches under it).
fn write_graph(dir: &Path) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = format!(
        r#"// The live page's test graph; the page's strokes land in `edited`.
Graph(
    format: 1,
    models: {{ "coarse": "{models}" }},
    nodes: {{
        "tile":     Load(path: "{tif}"),
        "filled":   FillVoids(input: "tile"),
        "coarse":   Resample(input: "filled", cell_size: 540.0),
        "area":     Crop(input: "coarse", x: 0, y: 0, width: 120, height: 120),
        "blurred":  Resample(input: "area", cell_size: 4320.0),
        "smooth":   Resample(input: "blurred", width: 120, height: 120),
        "edited":   MaskBlend(
            a: "area",
            b: "smooth",
        ),
        "restyled": SuperResolve(input: "edited", model: "coarse"),
        "a_view":   Export(input: "restyled", path: "restyled.tif"),
    }},
)
"#,
        models = root.join("models/srtm-540m").display(),
        tif = root.join("graphs/data/N28E083-annapurna.tif").display(),
    );
    let g = dir.join("live.ron");
    std::fs::write(&g, text).unwrap();
    g
}

/// `styledem watch --serve --message-format json` on `graph`, with its JSON
/// lines arriving on the returned channel.
fn serve(graph: &Path, out: &Path) -> (Child, mpsc::Receiver<Value>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .arg("watch")
        .arg(graph)
        .arg("--out")
        .arg(out)
        .args(["--serve", "--message-format", "json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Ok(v) = serde_json::from_str::<Value>(&line)
                && tx.send(v).is_err()
            {
                break;
            }
        }
    });
    (child, rx)
}

fn next(rx: &mpsc::Receiver<Value>, reason: &str) -> Value {
    loop {
        let v = rx
            .recv_timeout(Duration::from_secs(300))
            .unwrap_or_else(|_| panic!("no {reason:?} message from styledem watch"));
        if v["reason"] == reason {
            return v;
        }
    }
}

/// Node reports up to and including the next build's end.
fn next_build(rx: &mpsc::Receiver<Value>) -> (Vec<Value>, Value) {
    let mut nodes = Vec::new();
    loop {
        let v = next_any(rx);
        match v["reason"].as_str() {
            Some("node-finished") => nodes.push(v),
            Some("build-finished") => return (nodes, v),
            _ => {}
        }
    }
}

fn next_any(rx: &mpsc::Receiver<Value>) -> Value {
    rx.recv_timeout(Duration::from_secs(300))
        .expect("no message from styledem watch")
}

/// A raw HTTP/1.0 request (so that the body is not chunked); returns the status code and the body.
fn http(addr: &str, head: &str, body: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    write!(
        s,
        "{head}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut resp = Vec::new();
    let _ = s.read_to_end(&mut resp);
    let code = String::from_utf8_lossy(&resp[..resp.len().min(16)])
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let at = resp
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .map_or(resp.len(), |i| i + 4);
    (code, resp[at..].to_vec())
}

/// The address `watch --serve` says it serves at (`host:port`).
fn serving_addr(rx: &mpsc::Receiver<Value>) -> String {
    let url = next(rx, "serving")["url"].as_str().unwrap().to_string();
    url.trim_start_matches("http://")
        .trim_end_matches('/')
        .to_string()
}

/// A POST to the server at `addr`, with `origin` as its Origin header.
fn post(addr: &str, origin: Option<&str>, path: &str, body: &str) -> (u16, Vec<u8>) {
    let o = origin
        .map(|o| format!("\r\nOrigin: {o}"))
        .unwrap_or_default();
    http(
        addr,
        &format!("POST {path} HTTP/1.0\r\nHost: {addr}{o}"),
        body,
    )
}

fn strokes_of(graph: &Path) -> usize {
    let g = styledem::nodes::load(graph).unwrap();
    match &g.nodes["edited"] {
        styledem::nodes::Node::MaskBlend(m) => m.strokes.len(),
        _ => panic!("edited is not a MaskBlend"),
    }
}

#[test]
fn the_server_refuses_other_hosts_origins_and_names() {
    let tmp = tempfile::tempdir().unwrap();
    let graph = write_graph(tmp.path());
    let (mut child, rx) = serve(&graph, &tmp.path().join("out"));
    let addr = serving_addr(&rx);
    assert!(
        addr.starts_with("127.0.0.1:"),
        "loopback by default: {addr}"
    );
    let (_, done) = next_build(&rx);
    assert_eq!(done["success"], true, "{done}");
    let source = std::fs::read(&graph).unwrap();

    let get =
        |path: &str, host: &str| http(&addr, &format!("GET {path} HTTP/1.0\r\nHost: {host}"), "");
    let (code, body) = get("/api/state", &addr);
    assert_eq!(code, 200);
    let state: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(state["editable"][0]["node"], "edited");
    assert_eq!(state["editable"][0]["views"][0], "a_view");
    assert_eq!(get("/", &addr).0, 200);
    // DNS rebinding: another name for this address is refused.
    assert_eq!(get("/api/state", "attacker.example:80").0, 403);
    assert_eq!(get("/", "").0, 403);
    // Views are looked up by name; nothing the page names is opened.
    assert_eq!(get("/api/view?name=../../etc/passwd", &addr).0, 404);
    let (code, body) = get("/api/view?name=a_view", &addr);
    assert_eq!((code, body.len()), (200, 120 * 120 * 4));

    let stroke =
        r#"{"node":"edited","view":"a_view","tool":"circle","points":[[0.2,0.2]],"radius":0.05}"#;
    let post = |origin: Option<&str>, path: &str, body: &str| post(&addr, origin, path, body);
    let own = format!("http://{addr}");
    // Changes only from the page's own origin.
    assert_eq!(post(None, "/api/stroke", stroke).0, 403);
    assert_eq!(
        post(Some("http://evil.example"), "/api/stroke", stroke).0,
        403
    );
    // Unknown nodes, views and parameters, and values out of range.
    for bad in [
        stroke.replace("\"edited\"", "\"tile\""),
        stroke.replace("\"a_view\"", "\"/etc/passwd\""),
        stroke.replace("0.05", "-1"),
        stroke.replace("circle", "ridge"),
    ] {
        let (code, body) = post(Some(&own), "/api/stroke", &bad);
        assert_eq!(code, 400, "{bad}: {}", String::from_utf8_lossy(&body));
    }
    let (code, _) = post(
        Some(&own),
        "/api/param",
        r#"{"node":"restyled","field":"model","value":1}"#,
    );
    assert_eq!(code, 400);
    assert_eq!(
        std::fs::read(&graph).unwrap(),
        source,
        "refused requests wrote the graph"
    );

    // An accepted stroke is an edit of the graph file alone.
    let (code, body) = post(Some(&own), "/api/stroke", stroke);
    assert_eq!(code, 200, "{}", String::from_utf8_lossy(&body));
    assert_eq!(strokes_of(&graph), 1);
    let text = std::fs::read_to_string(&graph).unwrap();
    assert!(text.starts_with("// The live page's test graph"));
    assert!(
        text.contains("            b: \"smooth\",\n            strokes: [Circle(x: 24.0, y: 24.0, radius: 6.0, falloff: 0.0)],\n"),
        "{text}"
    );
    let (code, _) = post(
        Some(&own),
        "/api/param",
        r#"{"node":"edited","field":"feather","value":3}"#,
    );
    assert_eq!(code, 200);
    assert!(
        std::fs::read_to_string(&graph)
            .unwrap()
            .contains("feather: 3,")
    );
    let _ = child.kill();
    let _ = child.wait();
}

#[test]
fn a_stroke_on_the_page_lands_in_the_graph_and_rebuilds_its_patches() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let puppeteer = root.join("target/npm/node_modules/puppeteer-core");
    let have_chromium = Command::new("chromium")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !have_chromium || !puppeteer.is_dir() {
        assert!(
            !common::in_ci(),
            "CI must have chromium and puppeteer-core (.ci/test installs them)"
        );
        eprintln!("skipping: chromium or puppeteer-core is missing (run .ci/test once)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let graph = write_graph(tmp.path());
    let (mut child, rx) = serve(&graph, &tmp.path().join("out"));
    let url = next(&rx, "serving")["url"].as_str().unwrap().to_string();
    let (nodes, done) = next_build(&rx);
    assert_eq!(done["success"], true, "{done}");
    let patches = |nodes: &[Value]| {
        let sr = nodes
            .iter()
            .find(|n| n["id"] == "restyled")
            .expect("restyled ran");
        (
            sr["patches"]["computed"].as_u64().unwrap_or(0),
            sr["patches"]["cached"].as_u64().unwrap_or(0),
        )
    };
    let (first, _) = patches(&nodes);
    assert!(first > 1, "the first build computes every patch");

    let shot = std::env::var_os("STYLEDEM_PAGE_SCREENSHOT");
    let mut cmd = Command::new("node");
    cmd.arg(root.join("tests/browser/page-test.cjs"))
        .arg(&url)
        .env("PUPPETEER", &puppeteer);
    if let Some(s) = &shot {
        cmd.arg("--screenshot").arg(s);
    }
    let o = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let seen: Value = serde_json::from_str(stdout.trim().lines().last().unwrap()).unwrap();
    assert_eq!(seen["last_error"], "", "{seen}");
    // The page drew the hillshade and the 3D view.
    assert!(
        seen["before"]["gl_colours"].as_u64().unwrap() > 100,
        "{seen}"
    );
    assert_eq!(seen["before"]["node"], "edited");
    // The graph file gained the stroke (a drag: a polyline).
    assert_eq!(strokes_of(&graph), 1);
    let text = std::fs::read_to_string(&graph).unwrap();
    assert!(text.contains("strokes: [Polyline(points: ["), "{text}");
    // The rebuild recomputed only the patches under the stroke.
    let (nodes, done) = next_build(&rx);
    assert_eq!(done["success"], true, "{done}");
    let (computed, cached) = patches(&nodes);
    assert!(
        computed >= 1 && cached >= 1 && computed + cached == first,
        "patches after the stroke: {computed} computed, {cached} cached of {first}"
    );
    // And the page's image changed.
    assert_eq!(seen["hill_changed"], true, "{seen}");
    assert_ne!(seen["before"]["digest"], seen["after"]["digest"]);
    assert!(
        seen["after"]["status"]
            .as_str()
            .unwrap()
            .contains(&format!("restyled: {computed} of {first} patches computed")),
        "{seen}"
    );
    let _ = child.kill();
    let _ = child.wait();
}

#[test]
fn sketch_strokes_from_the_page_land_in_a_vector_sketch() {
    let tmp = tempfile::tempdir().unwrap();
    let graph = tmp.path().join("sketch.ron");
    std::fs::write(
        &graph,
        r#"Graph(
    format: 1,
    nodes: {
        // Drawn on the page.
        "sketch": Sketch(width: 48, height: 32, cell_size: 540.0, base: 400.0),
        "view":   Export(input: "sketch", path: "sketch.tif"),
    },
)
"#,
    )
    .unwrap();
    let (mut child, rx) = serve(&graph, &tmp.path().join("out"));
    let addr = serving_addr(&rx);
    assert_eq!(next_build(&rx).1["success"], true);
    let own = format!("http://{addr}");
    let post = |body: &str| post(&addr, Some(&own), "/api/stroke", body);
    let (code, body) = post(
        r#"{"node":"sketch","view":"view","tool":"ridge","points":[[0.1,0.5],[0.5,0.4],[0.9,0.5]],"radius":0.05,"elevation":2500}"#,
    );
    assert_eq!(code, 200, "{}", String::from_utf8_lossy(&body));
    let (nodes, done) = next_build(&rx);
    assert_eq!(done["success"], true, "{done}");
    assert!(
        nodes
            .iter()
            .any(|n| n["id"] == "sketch" && n["status"] == "computed")
    );
    let (code, _) = post(
        r#"{"node":"sketch","view":"view","tool":"peak","points":[[0.5,0.4]],"radius":0.1,"elevation":3000}"#,
    );
    assert_eq!(code, 200);
    let text = std::fs::read_to_string(&graph).unwrap();
    // The view is 48 cells wide: radius 0.05 → a ridge 4.8 cells wide.
    assert!(
        text.contains("Ridge(points: [(4.8, 16.0, 2500.0), (24.0, 12.8, 2500.0), (43.2, 16.0, 2500.0)], width: 4.8)"),
        "{text}"
    );
    assert!(
        text.contains("Peak(x: 24.0, y: 12.8, elevation: 3000.0, radius: 4.8)"),
        "{text}"
    );
    assert!(text.contains("// Drawn on the page."));
    let g = styledem::nodes::load(&graph).unwrap();
    match &g.nodes["sketch"] {
        styledem::nodes::Node::Sketch(s) => assert_eq!(s.strokes.len(), 2),
        _ => panic!("not a Sketch"),
    }
    // The rebuilt sketch rises to the peak (cell centres lie beside it).
    assert_eq!(next_build(&rx).1["success"], true);
    let (_, heights) = http(
        &addr,
        &format!("GET /api/view?name=view HTTP/1.0\r\nHost: {addr}"),
        "",
    );
    let max = heights
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .fold(f32::MIN, f32::max);
    assert!(max > 2900.0 && max <= 3000.5, "highest {max}");
    let _ = child.kill();
    let _ = child.wait();
}
