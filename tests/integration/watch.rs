//! `styledem watch` end to end: an edit saved by writing a temporary file and
//! renaming it over the graph (as editors do) rebuilds the output; an invalid
//! save prints the error and keeps the last good output; the next good save
//! rebuilds. Once with file-system events, once with --poll.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use styledem::heightfield::{Crs, GeoRef, Heightfield};
use styledem::io::{self, WriteOptions};

fn graph(cell: f64) -> String {
    format!(
        r#"Graph(
    format: 1,
    nodes: {{
        "dem": Load(path: "in.tif"),
        "small": Resample(input: "dem", cell_size: {cell:?}),
        "out": Export(input: "small", path: "out.tif"),
    }},
)
"#
    )
}

fn save_by_rename(path: &Path, text: &str) {
    let tmp = path.with_extension("ron.tmp~");
    std::fs::write(&tmp, text).unwrap();
    std::fs::rename(&tmp, path).unwrap();
}

/// Waits for a stderr line containing `what`; returns the lines seen.
fn wait_for(rx: &mpsc::Receiver<String>, what: &str) -> Vec<String> {
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut seen = Vec::new();
    while Instant::now() < deadline {
        if let Ok(line) = rx.recv_timeout(Duration::from_millis(200)) {
            let hit = line.contains(what);
            seen.push(line);
            if hit {
                return seen;
            }
        }
    }
    panic!("no line with {what:?} within 30 s; saw {seen:#?}");
}

fn run(poll: bool) {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = (0..64 * 64)
        .map(|i| ((i % 64) as f32 * 0.7).sin() * 50.0 + (i / 64) as f32)
        .collect();
    let geo = |w: f64| GeoRef {
        crs: Some(Crs::from_epsg(32633)),
        transform: [500000.0, w, 0.0, 6000000.0, 0.0, -w],
        pixel_is_point: false,
        geokeys: None,
    };
    let hf = Heightfield::new(64, 64, data, 10.0)
        .unwrap()
        .with_georef(Some(geo(10.0)));
    io::write(&hf, &d.join("in.tif"), &WriteOptions::default()).unwrap();
    let g = d.join("g.ron");
    std::fs::write(&g, graph(20.0)).unwrap();

    let mut cmd = Command::new(env!("CARGO_BIN_EXE_styledem"));
    cmd.arg("watch")
        .arg(&g)
        .stderr(Stdio::piped())
        .stdout(Stdio::null());
    if poll {
        cmd.arg("--poll");
    }
    let mut child = cmd.spawn().unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        wait_for(&rx, "built:");
        let out = d.join("out.tif");
        assert_eq!(io::read(&out).unwrap().width(), 32);

        save_by_rename(&g, &graph(40.0));
        wait_for(&rx, "built:");
        assert_eq!(io::read(&out).unwrap().width(), 16);

        save_by_rename(&g, &graph(40.0).replace("Resample(", "Resampel("));
        let lines = wait_for(&rx, "last good outputs are kept");
        let text = lines.join("\n");
        assert!(
            text.contains("g.ron:5:") && text.contains("did you mean `Resample`"),
            "{text}"
        );
        assert_eq!(io::read(&out).unwrap().width(), 16);

        save_by_rename(&g, &graph(10.0));
        wait_for(&rx, "built:");
        assert_eq!(io::read(&out).unwrap().width(), 64);

        // An input deleted and recreated with new content is picked up.
        std::fs::remove_file(d.join("in.tif")).unwrap();
        wait_for(&rx, "last good outputs are kept");
        let bigger = Heightfield::filled(128, 128, 5.0, 10.0)
            .unwrap()
            .with_georef(Some(geo(10.0)));
        io::write(&bigger, &d.join("in.tif"), &WriteOptions::default()).unwrap();
        wait_for(&rx, "built:");
        assert_eq!(io::read(&out).unwrap().width(), 128);
    }));
    let _ = child.kill();
    let _ = child.wait();
    if let Err(e) = result {
        std::panic::resume_unwind(e);
    }
}

#[test]
fn watch_rebuilds_on_atomic_saves_and_keeps_outputs_on_errors() {
    run(false);
}

#[test]
fn watch_with_polling() {
    run(true);
}
