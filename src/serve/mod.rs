//! `styledem watch GRAPH --serve`: a live page of the graph's exports.
//!
//! A small HTTP server (tiny_http, one thread per request) that serves a
//! page built into the binary (`page.html`, `page.js`: a hillshade and a
//! WebGL 3D view of every exported heightfield, the build status and
//! errors), pushes each finished rebuild to the page as a server-sent event,
//! and turns the page's brush strokes and sliders into textual edits of the
//! graph file (`graph::edit`), which the watcher then rebuilds like any
//! other save. The graph file stays the source of truth: the server keeps no
//! terrain state of its own beyond the last build's values.
//!
//! Its contract with the browser:
//! - it listens where it is told (loopback unless the user says otherwise)
//!   and answers only requests whose `Host` is its own address (no DNS
//!   rebinding), and changes only on a `POST` whose `Origin` is its own;
//! - the only file it writes is the graph it serves, and it opens no path
//!   the page names: nodes and views are looked up by name in the graph and
//!   the last build.

mod views;

use std::io::{Read, Write};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use serde::Deserialize;
use serde_json::{Value as Json, json};

use crate::graph::GraphError;
use crate::graph::edit::{self, Edit};
use crate::nodes::WatchEvent;

pub use views::{View, ViewSet};

const PAGE_HTML: &str = include_str!("page.html");
const PAGE_JS: &str = include_str!("page.js");
/// The largest request body the page sends (a stroke of many points).
const MAX_BODY: u64 = 256 * 1024;
/// Event streams open at once; more are refused.
const MAX_STREAMS: usize = 32;

/// What the server shares between the watcher and its request threads.
struct Shared {
    graph: PathBuf,
    addr: SocketAddr,
    state: Mutex<State>,
    changed: Condvar,
}

#[derive(Default)]
struct State {
    /// Bumped by every finished build, failed or not.
    version: u64,
    /// The last build's status line, as the page shows it.
    status: Json,
    views: ViewSet,
    streams: usize,
}

/// A running server; it stops when the process ends.
pub struct Server {
    shared: Arc<Shared>,
}

impl Server {
    /// Starts serving `graph` on `addr` (port 0: a free port).
    pub fn start(addr: SocketAddr, graph: &Path) -> std::io::Result<Server> {
        let http = tiny_http::Server::http(addr).map_err(std::io::Error::other)?;
        let addr = http
            .server_addr()
            .to_ip()
            .ok_or_else(|| std::io::Error::other("the server is not on an IP address"))?;
        let shared = Arc::new(Shared {
            graph: std::path::absolute(graph).unwrap_or_else(|_| graph.to_path_buf()),
            addr,
            state: Mutex::new(State {
                status: json!({ "state": "building" }),
                ..Default::default()
            }),
            changed: Condvar::new(),
        });
        let s = shared.clone();
        std::thread::spawn(move || {
            for req in http.incoming_requests() {
                let s = s.clone();
                std::thread::spawn(move || handle(&s, req));
            }
        });
        Ok(Server { shared })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.shared.addr
    }

    /// The page's address.
    pub fn url(&self) -> String {
        format!("http://{}/", self.shared.addr)
    }

    /// Takes in a watcher event: a finished build replaces the views and
    /// tells every open page.
    pub fn update(&self, ev: &WatchEvent<'_>) {
        // The views are made (shrunk, copied) before the lock is taken, so
        // the page's requests do not wait on them.
        let views = match ev {
            WatchEvent::Built(report, graph, _) => Some(ViewSet::of_build(graph, report)),
            _ => None,
        };
        let Ok(mut st) = self.shared.state.lock() else {
            return;
        };
        match ev {
            WatchEvent::Built(report, _, took) => {
                st.views = views.unwrap_or_default();
                let patches: Vec<Json> = report
                    .nodes
                    .iter()
                    .filter_map(|n| {
                        n.patches.map(|t| {
                            json!({ "node": n.id, "kind": n.kind,
                                    "computed": t.computed, "cached": t.cached })
                        })
                    })
                    .collect();
                st.status = json!({
                    "state": "built",
                    "computed": report.computed,
                    "cached": report.cached,
                    "ms": took.as_secs_f64() * 1e3,
                    "patches": patches,
                });
            }
            WatchEvent::Failed(e) => st.status = error_json(e),
            WatchEvent::Superseded => return,
        }
        st.version += 1;
        self.shared.changed.notify_all();
    }
}

fn error_json(e: &GraphError) -> Json {
    let mut v = json!({
        "state": "failed",
        "file": e.file.display().to_string(),
        "message": e.message,
    });
    if let Some((line, column)) = e.line_col() {
        v["line"] = json!(line);
        v["column"] = json!(column);
    }
    if let Some(h) = &e.help {
        v["help"] = json!(h);
    }
    v
}

fn header<'a>(req: &'a tiny_http::Request, name: &'static str) -> Option<&'a str> {
    req.headers()
        .iter()
        .find(|h| h.field.equiv(name))
        .map(|h| h.value.as_str())
}

/// The `Host` values that name this server: its address, and for a loopback
/// or unspecified bind, `localhost` and the loopback addresses, each with
/// the port.
fn own_host(addr: SocketAddr, host: &str) -> bool {
    let port = addr.port();
    if host == addr.to_string() {
        return true;
    }
    let ip = addr.ip();
    if ip.is_loopback() || ip.is_unspecified() {
        return [
            format!("localhost:{port}"),
            format!("127.0.0.1:{port}"),
            format!("[::1]:{port}"),
        ]
        .iter()
        .any(|h| h == host);
    }
    false
}

type Reply = tiny_http::Response<std::io::Cursor<Vec<u8>>>;

fn reply(code: u16, content_type: &str, body: impl Into<Vec<u8>>) -> Reply {
    let mut r = tiny_http::Response::from_data(body.into()).with_status_code(code);
    for (k, v) in [
        ("Content-Type", content_type),
        ("Cache-Control", "no-store"),
        ("X-Content-Type-Options", "nosniff"),
        (
            "Content-Security-Policy",
            "default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'",
        ),
    ] {
        if let Ok(h) = tiny_http::Header::from_bytes(k, v) {
            r.add_header(h);
        }
    }
    r
}

fn json_reply(code: u16, v: &Json) -> Reply {
    reply(code, "application/json", v.to_string())
}

fn refuse(code: u16, message: &str) -> Reply {
    json_reply(code, &json!({ "ok": false, "message": message }))
}

fn handle(s: &Shared, mut req: tiny_http::Request) {
    let host_ok = header(&req, "Host").is_some_and(|h| own_host(s.addr, h));
    if !host_ok {
        let _ = req.respond(refuse(
            403,
            "this server answers only requests to its own address",
        ));
        return;
    }
    let url = req.url().to_string();
    let (path, query) = url.split_once('?').unwrap_or((url.as_str(), ""));
    let method = req.method().clone();
    use tiny_http::Method::{Get, Post};
    let response = match (&method, path) {
        (Get, "/") => reply(200, "text/html; charset=utf-8", PAGE_HTML),
        (Get, "/page.js") => reply(200, "text/javascript; charset=utf-8", PAGE_JS),
        (Get, "/favicon.ico") => reply(204, "image/x-icon", Vec::new()),
        (Get, "/api/state") => state(s),
        (Get, "/api/view") => view(s, query),
        (Get, "/api/events") => return events(s, req),
        (Post, "/api/stroke" | "/api/param") => {
            let origin = header(&req, "Origin");
            let own = format!("http://{}", header(&req, "Host").unwrap_or_default());
            if origin != Some(own.as_str()) {
                refuse(403, "changes are accepted only from this server's own page")
            } else {
                let mut body = Vec::new();
                match req.as_reader().take(MAX_BODY + 1).read_to_end(&mut body) {
                    Ok(n) if n as u64 > MAX_BODY => refuse(413, "the request is too large"),
                    Ok(_) => change(s, path, &body),
                    Err(_) => refuse(400, "could not read the request"),
                }
            }
        }
        (Get | Post, _) => refuse(404, "no such page"),
        _ => refuse(405, "method not allowed"),
    };
    let _ = req.respond(response);
}

/// What `/api/state` answers and each build event carries.
fn state_json(s: &Shared, st: &State) -> Json {
    json!({
        "graph": s.graph.file_name().map(|n| n.to_string_lossy().to_string()),
        "version": st.version,
        "status": st.status,
        "views": st.views.views_json(),
        "editable": st.views.editable_json(),
        "params": st.views.params_json(),
    })
}

fn state(s: &Shared) -> Reply {
    match s.state.lock() {
        Ok(st) => json_reply(200, &state_json(s, &st)),
        Err(_) => refuse(500, "the server's state is unavailable"),
    }
}

/// `GET /api/view?name=EXPORT`: the view's heights, f32 little-endian,
/// row-major north up (its size and range are in `/api/state`).
fn view(s: &Shared, query: &str) -> Reply {
    let name = query
        .split('&')
        .find_map(|kv| kv.strip_prefix("name="))
        .map(percent_decode)
        .unwrap_or_default();
    let Ok(st) = s.state.lock() else {
        return refuse(500, "the server's state is unavailable");
    };
    match st.views.get(&name) {
        Some(v) => reply(
            200,
            "application/octet-stream",
            v.heights
                .iter()
                .flat_map(|h| h.to_le_bytes())
                .collect::<Vec<u8>>(),
        ),
        None => refuse(404, "no such view"),
    }
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = (b[i] == b'%')
            .then(|| b.get(i + 1..i + 3))
            .flatten()
            .and_then(|h| std::str::from_utf8(h).ok())
            .and_then(|h| u8::from_str_radix(h, 16).ok());
        match (b[i], hex) {
            (_, Some(v)) => {
                out.push(v);
                i += 3;
            }
            (b'+', None) => {
                out.push(b' ');
                i += 1;
            }
            (c, None) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// `GET /api/events`: a server-sent event `build` (the build's version and
/// what `/api/state` would answer) after every finished build, and a comment every 15 s to keep it open.
fn events(s: &Shared, req: tiny_http::Request) {
    {
        let Ok(mut st) = s.state.lock() else { return };
        if st.streams >= MAX_STREAMS {
            drop(st);
            let _ = req.respond(refuse(503, "too many open pages"));
            return;
        }
        st.streams += 1;
    }
    let mut w = req.into_writer();
    let head = "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n";
    let mut seen = u64::MAX;
    let mut ok = w.write_all(head.as_bytes()).is_ok();
    while ok {
        let msg = {
            let Ok(st) = s.state.lock() else { break };
            let (st, _) = match s
                .changed
                .wait_timeout_while(st, Duration::from_secs(15), |st| st.version == seen)
            {
                Ok(r) => r,
                Err(_) => break,
            };
            if st.version == seen {
                ":\n\n".to_string()
            } else {
                seen = st.version;
                format!(
                    "event: build\ndata: {}\n\n",
                    json!({ "version": st.version, "state": state_json(s, &st) })
                )
            }
        };
        ok = w.write_all(msg.as_bytes()).is_ok() && w.flush().is_ok();
    }
    if let Ok(mut st) = s.state.lock() {
        st.streams = st.streams.saturating_sub(1);
    }
}

/// A brush stroke or a sketch stroke from the page, in the view's
/// normalised coordinates (0..1 from the view's top-left corner).
#[derive(Deserialize)]
struct StrokeRequest {
    node: String,
    view: String,
    tool: String,
    points: Vec<(f64, f64)>,
    /// Half the brush's width, as a share of the view's width.
    radius: f64,
    #[serde(default)]
    falloff: f64,
    /// Sketch strokes' elevation, metres.
    #[serde(default)]
    elevation: f64,
}

#[derive(Deserialize)]
struct ParamRequest {
    node: String,
    field: String,
    value: f64,
}

fn change(s: &Shared, path: &str, body: &[u8]) -> Reply {
    let edit = {
        let Ok(st) = s.state.lock() else {
            return refuse(500, "the server's state is unavailable");
        };
        let made = if path == "/api/stroke" {
            serde_json::from_slice::<StrokeRequest>(body)
                .map_err(|e| e.to_string())
                .and_then(|r| {
                    st.views.stroke_edit(
                        &r.node,
                        &r.view,
                        &r.tool,
                        &r.points,
                        r.radius,
                        r.falloff,
                        r.elevation,
                    )
                })
        } else {
            serde_json::from_slice::<ParamRequest>(body)
                .map_err(|e| e.to_string())
                .and_then(|r| st.views.param_edit(&r.node, &r.field, r.value))
        };
        match made {
            Ok(e) => e,
            Err(m) => return refuse(400, &m),
        }
    };
    match write_edit(&s.graph, &edit) {
        Ok(()) => json_reply(200, &json!({ "ok": true })),
        Err(m) => refuse(409, &m),
    }
}

/// Applies `edit` to the graph file as it is on disk now (the user may have
/// saved it from an editor since the last build).
fn write_edit(graph: &Path, edit: &Edit) -> Result<(), String> {
    edit::apply_to_file::<crate::nodes::Node>(graph, edit).map_err(|e| match e.line_col() {
        Some((l, c)) => format!("{}:{l}:{c}: {}", e.file.display(), e.message),
        None => format!("{}: {}", e.file.display(), e.message),
    })
}
