//! `styledem dataset` on real tiles: the file holds consistent, normalised
//! patches; excluded tiles contribute nothing; the output is deterministic.

use crate::common;

use std::process::Command;

use safetensors::SafeTensors;

fn cut(args: &[&str], out: &std::path::Path, tiles: &[std::path::PathBuf]) -> Vec<u8> {
    let o = Command::new(env!("CARGO_BIN_EXE_styledem"))
        .arg("dataset")
        .args(args)
        .arg("--out")
        .arg(out)
        .args(tiles)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::read(out).unwrap()
}

#[test]
fn dataset_of_real_tiles() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    let names = ["N50E014", "N50E015", "N51E014", "N51E015"];
    let tiles: Vec<_> = names
        .iter()
        .map(|n| dem.join(format!("srtm3/{n}.tif")))
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "--cell-size",
        "540",
        "--size",
        "32",
        "--stride",
        "16",
        "--f32",
    ];
    let bytes = cut(&args, &dir.path().join("a.safetensors"), &tiles);
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let patches = st.tensor("patches").unwrap();
    let n = patches.shape()[0];
    assert!(n > 20, "{n} patches");
    assert_eq!(patches.shape(), &[n, 1, 32, 32]);
    let values: Vec<f32> = patches
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let range: Vec<f32> = st
        .tensor("range_m")
        .unwrap()
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let class = st.tensor("relief_class").unwrap().data().to_vec();
    for k in 0..n {
        let p = &values[k * 1024..(k + 1) * 1024];
        let lo = p.iter().cloned().fold(f32::INFINITY, f32::min);
        let hi = p.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        assert!(
            (lo + 1.0).abs() < 1e-5 && (hi - 1.0).abs() < 1e-5,
            "patch {k}: {lo}..{hi}"
        );
        let (min, max) = (range[2 * k], range[2 * k + 1]);
        assert!(min > -100.0 && max < 3000.0 && max - min >= 10.0);
        assert_eq!(class[k], styledem::dataset::relief_class(max - min));
    }
    // Deterministic, and exclusion removes a tile entirely.
    let again = cut(&args, &dir.path().join("b.safetensors"), &tiles);
    assert!(bytes == again, "two runs give the same bytes");
    let mut ex_args = args.to_vec();
    ex_args.extend(["--exclude", "N50E015"]);
    let ex = cut(&ex_args, &dir.path().join("c.safetensors"), &tiles);
    let (_, md) = SafeTensors::read_metadata(&ex).unwrap();
    let md = md.metadata().clone().unwrap();
    assert!(!md["tiles"].contains("N50E015") && md["excluded"].contains("N50E015"));
    let n_ex = SafeTensors::deserialize(&ex)
        .unwrap()
        .tensor("patches")
        .unwrap()
        .shape()[0];
    assert!(n_ex < n);
}
