//! Complete breaching agrees with RichDEM's `BreachDepressions` (Lindsay 2016)
//! on real DEMs: the volume removed within 1 %. Needs Python with `richdem`
//! (PyPI `richdem2`) and numpy, which `.ci/test` installs; skips without them
//! outside CI.

mod common;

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

fn have_richdem() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import richdem, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok || !common::in_ci(),
        "CI must have richdem (pip install richdem2 numpy)"
    );
    if !ok {
        eprintln!("skipping: Python richdem is not installed (pip install richdem2 numpy)");
    }
    ok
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
        let hf = styledem::io::read(&dem.join(format!("srtm3/{tile}.tif"))).unwrap();
        let mut hf = to_square_cells(&hf, None).unwrap();
        styledem::terrain::fill_voids(&mut hf).unwrap();
        let hf = hf
            .crop(0, 0, hf.width().min(700), hf.height().min(700))
            .unwrap();
        let raw = dir.path().join(format!("{tile}.f32"));
        let bytes: Vec<u8> = hf.data().iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&raw, bytes).unwrap();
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
