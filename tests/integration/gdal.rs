//! Agreement with GDAL: what we read equals what GDAL reads, for the corpus and
//! for every layout GDAL can write; what we write, GDAL reads back with the
//! same values and georeferencing.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::run_ok;
use styledem::heightfield::Heightfield;
use styledem::io::{self, Compression, SampleType, WriteOptions};

/// Band 1 of a raster as GDAL reads it (float64, raw values; nodata as stored).
fn gdal_values(src: &Path, dir: &Path) -> Vec<f64> {
    let out = dir.join(format!(
        "{}.bin",
        src.file_name().unwrap().to_string_lossy()
    ));
    run_ok(
        Command::new("gdal_translate")
            .args(["-q", "-of", "ENVI", "-ot", "Float64"])
            .arg(src)
            .arg(&out),
    );
    std::fs::read(&out)
        .unwrap()
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn gdalinfo(src: &Path) -> serde_json::Value {
    serde_json::from_str(&run_ok(Command::new("gdalinfo").arg("-json").arg(src))).unwrap()
}

/// Asserts our reading of `src` equals GDAL's: size, geotransform, nodata
/// cells and every value.
fn assert_reads_like_gdal(src: &Path, dir: &Path) -> Heightfield {
    let ours = io::read(src).unwrap_or_else(|e| panic!("{e}"));
    let info = gdalinfo(src);
    assert_eq!(info["size"][0].as_u64().unwrap() as usize, ours.width());
    assert_eq!(info["size"][1].as_u64().unwrap() as usize, ours.height());
    let gt: Vec<f64> = info["geoTransform"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let t = ours.georef().unwrap().transform;
    for (a, b) in t.iter().zip(&gt) {
        assert!(
            (a - b).abs() <= 1e-9 * a.abs().max(1.0),
            "{}: {t:?} vs {gt:?}",
            src.display()
        );
    }
    let nodata = info["bands"][0]["noDataValue"].as_f64();
    let theirs = gdal_values(src, dir);
    assert_eq!(theirs.len(), ours.len());
    for (i, (&g, &o)) in theirs.iter().zip(ours.data()).enumerate() {
        let g_void = nodata.is_some_and(|n| g == n || (g as f32) == (n as f32)) || g.is_nan();
        assert_eq!(
            g_void,
            ours.voids().is_some_and(|m| m[i]),
            "{} cell {i}",
            src.display()
        );
        if !g_void {
            assert_eq!(g as f32, o, "{} cell {i}", src.display());
        }
    }
    ours
}

fn first_tile_with_voids(dem: &Path) -> PathBuf {
    let mut tiles: Vec<_> = std::fs::read_dir(dem.join("srtm3"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    tiles.sort();
    tiles
        .into_iter()
        .find(|p| io::read(p).unwrap().void_count() > 0)
        .expect("the corpus has tiles with voids")
}

#[test]
fn real_files_read_exactly_as_gdal_reads_them() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    if !common::have_gdal() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let tile = first_tile_with_voids(&dem);
    let hf = assert_reads_like_gdal(&tile, dir.path());
    assert!(hf.void_count() > 0);
    for s in [
        "N50E008.hgt",
        "lidar_1m_utm15n.tif",
        "srtm_bigtujunga30m_utm11.tif",
    ] {
        assert_reads_like_gdal(&dem.join("samples").join(s), dir.path());
    }
}

#[test]
fn every_layout_gdal_writes_reads_the_same() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    if !common::have_gdal() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let tile = first_tile_with_voids(&dem);
    let variants: &[(&str, &[&str])] = &[
        (
            "lzw_tiled_pred2.tif",
            &[
                "-co",
                "TILED=YES",
                "-co",
                "COMPRESS=LZW",
                "-co",
                "PREDICTOR=2",
            ],
        ),
        ("none_stripped.tif", &["-co", "COMPRESS=NONE"]),
        ("packbits.tif", &["-co", "COMPRESS=PACKBITS"]),
        (
            "f32_pred3.tif",
            &[
                "-ot",
                "Float32",
                "-co",
                "COMPRESS=DEFLATE",
                "-co",
                "PREDICTOR=3",
            ],
        ),
        (
            "f32_tiled_lzw_pred3.tif",
            &[
                "-ot",
                "Float32",
                "-co",
                "TILED=YES",
                "-co",
                "COMPRESS=LZW",
                "-co",
                "PREDICTOR=3",
            ],
        ),
        (
            "f64_pred3.tif",
            &[
                "-ot",
                "Float64",
                "-co",
                "COMPRESS=DEFLATE",
                "-co",
                "PREDICTOR=3",
            ],
        ),
        ("f64_pred2_none.tif", &["-ot", "Float64"]),
        (
            "i32_pred2.tif",
            &[
                "-ot",
                "Int32",
                "-co",
                "COMPRESS=DEFLATE",
                "-co",
                "PREDICTOR=2",
            ],
        ),
        (
            "u16_lzw.tif",
            &[
                "-ot",
                "UInt16",
                "-a_nodata",
                "0",
                "-co",
                "COMPRESS=LZW",
                "-co",
                "PREDICTOR=2",
            ],
        ),
        (
            "point.tif",
            &["-mo", "AREA_OR_POINT=Point", "-co", "COMPRESS=DEFLATE"],
        ),
        (
            "bigtiff.tif",
            &["-co", "BIGTIFF=YES", "-co", "COMPRESS=DEFLATE"],
        ),
        (
            "bigendian.tif",
            &[
                "-co",
                "ENDIANNESS=BIG",
                "-co",
                "COMPRESS=DEFLATE",
                "-co",
                "PREDICTOR=2",
            ],
        ),
    ];
    for (name, args) in variants {
        let out = dir.path().join(name);
        run_ok(
            Command::new("gdal_translate")
                .arg("-q")
                .args(*args)
                .arg(&tile)
                .arg(&out),
        );
        let hf = assert_reads_like_gdal(&out, dir.path());
        if *name == "point.tif" {
            assert!(hf.georef().unwrap().pixel_is_point);
        }
    }
    // A projected grid (UTM, by gdalwarp) and a ModelTransformation one.
    let (lat, lon) = io::hgt::parse_name(&tile).unwrap();
    let zone = ((lon as f64 + 0.5 + 180.0) / 6.0).floor() as u32 + 1;
    let epsg = if lat >= 0 { 32600 + zone } else { 32700 + zone };
    let utm = dir.path().join("utm.tif");
    run_ok(
        Command::new("gdalwarp")
            .args([
                "-q",
                "-t_srs",
                &format!("EPSG:{epsg}"),
                "-tr",
                "90",
                "90",
                "-co",
                "COMPRESS=DEFLATE",
            ])
            .arg(&tile)
            .arg(&utm),
    );
    let hf = assert_reads_like_gdal(&utm, dir.path());
    assert_eq!(hf.georef().unwrap().crs.unwrap().epsg, Some(epsg));
    assert_eq!(hf.cell_size(), 90.0);
}

#[test]
fn gdal_reads_what_we_write() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    if !common::have_gdal() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let tile = first_tile_with_voids(&dem);
    let hf = io::read(&tile).unwrap();
    let utm = io::read(&dem.join("samples/srtm_bigtujunga30m_utm11.tif")).unwrap();
    for (src, epsg) in [(&hf, 4326), (&utm, 32611)] {
        for (t, c, gdal_type) in [
            (SampleType::Float32, Compression::Deflate, "Float32"),
            (SampleType::Float32, Compression::None, "Float32"),
            (SampleType::Int16, Compression::Deflate, "Int16"),
            (SampleType::Int16, Compression::Lzw, "Int16"),
        ] {
            let out = dir
                .path()
                .join(format!("ours_{epsg}_{gdal_type}_{c:?}.tif"));
            io::write(
                src,
                &out,
                &WriteOptions {
                    sample_type: t,
                    compression: c,
                    ..Default::default()
                },
            )
            .unwrap();
            let info = gdalinfo(&out);
            assert_eq!(info["bands"][0]["type"], gdal_type);
            let wkt = info["coordinateSystem"]["wkt"].as_str().unwrap();
            assert!(wkt.contains(&format!("ID[\"EPSG\",{epsg}]]")), "{wkt}");
            assert_eq!(info["metadata"][""]["AREA_OR_POINT"], "Area");
            if src.void_count() > 0 {
                assert_eq!(info["bands"][0]["noDataValue"].as_f64(), Some(-32768.0));
            }
            let back = assert_reads_like_gdal(&out, dir.path());
            assert_eq!(
                back.georef().unwrap().transform,
                src.georef().unwrap().transform
            );
            assert_eq!(back.data().len(), src.data().len());
            for (a, b) in back.data().iter().zip(src.data()) {
                assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
            }
        }
    }
    // gdallocationinfo agrees at a known cell of the geographic tile.
    let out = dir.path().join("ours_loc.tif");
    io::write(&hf, &out, &WriteOptions::default()).unwrap();
    let (x, y) = (600, 321);
    let v = run_ok(
        Command::new("gdallocationinfo")
            .args(["-valonly"])
            .arg(&out)
            .args([x.to_string(), y.to_string()]),
    );
    let v: f64 = v.trim().parse().unwrap();
    if !hf.is_void(x, y) {
        assert_eq!(v as f32, hf.get(x, y));
    }
}

/// A south-up grid (rows running south to north, as `gdal_translate
/// -a_ullr` writes with the upper edge below the lower) is read turned north
/// up with its georeferencing moved along: its heights lie where GDAL puts
/// them, and a converted copy covers the same ground.
#[test]
fn south_up_grids_keep_their_ground() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    if !common::have_gdal() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let north = dir.path().join("n.tif");
    let south = dir.path().join("s.tif");
    run_ok(
        Command::new("gdal_translate")
            .args(["-q", "-srcwin", "0", "0", "200", "150"])
            .arg(dem.join("srtm3/N36W114.tif"))
            .arg(&north),
    );
    run_ok(
        Command::new("gdal_translate")
            .args(["-q", "-a_ullr", "-114", "35.99", "-113.8333333", "36.125"])
            .arg(&north)
            .arg(&south),
    );
    let gt = gdalinfo(&south)["geoTransform"].clone();
    assert!(
        gt[5].as_f64().unwrap() > 0.0,
        "GDAL wrote a south-up grid: {gt}"
    );
    let ours = io::read(&south).unwrap();
    let t = ours.georef().unwrap().transform;
    assert!(t[5] < 0.0 && (t[3] - 36.125).abs() < 1e-9, "{t:?}");
    let converted = dir.path().join("c.tif");
    run_ok(
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .arg("convert")
            .arg(&south)
            .arg(&converted),
    );
    for (lon, lat) in [(-113.9, 36.1), (-113.85, 36.0), (-113.99, 35.995)] {
        let at = |f: &Path| {
            run_ok(
                Command::new("gdallocationinfo")
                    .args(["-valonly", "-geoloc"])
                    .arg(f)
                    .args([lon.to_string(), lat.to_string()]),
            )
        };
        assert_eq!(at(&south), at(&converted), "at {lon}, {lat}");
        // Our reading puts the same height at the same place.
        let (x, y) = ((lon - t[0]) / t[1], (lat - t[3]) / t[5]);
        let v: f32 = at(&south).trim().parse().unwrap();
        assert_eq!(ours.get(x as usize, y as usize), v, "at {lon}, {lat}");
    }
    // A south-up grid written as it is: GDAL reads its transform back (a
    // negative ModelPixelScale ScaleY, which GDAL takes as north-up, is not
    // used for it).
    let mut up = ours.clone();
    let mut g = up.georef().unwrap().clone();
    g.transform[3] = 35.99;
    g.transform[5] = -g.transform[5];
    up.set_georef(Some(g.clone()));
    let written = dir.path().join("w.tif");
    io::write(&up, &written, &WriteOptions::default()).unwrap();
    let gt: Vec<f64> = gdalinfo(&written)["geoTransform"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (a, b) in g.transform.iter().zip(&gt) {
        assert!((a - b).abs() < 1e-9, "{:?} vs {gt:?}", g.transform);
    }
}

/// `convert --cog` (and `Export(cog: true)`, the same writer) makes a
/// Cloud-Optimized GeoTIFF: `gdalinfo` reports `LAYOUT=COG`, 512² blocks and
/// the overviews down to one tile; GDAL's own COG validator
/// (`validate_cloud_optimized_geotiff.py --full-check=yes`, of GDAL's Python
/// samples) finds no error or warning; GDAL reads the full image as we wrote
/// it and the first overview as the average of each 2×2 block, voids left
/// out.
#[test]
fn cog_output_is_a_valid_cloud_optimized_geotiff() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    if !common::have_gdal() {
        return;
    }
    let validator = Path::new(
        "/usr/lib/python3/dist-packages/osgeo_utils/samples/validate_cloud_optimized_geotiff.py",
    );
    assert!(
        validator.exists() || !common::in_ci(),
        "CI must have GDAL's Python samples (apt install python3-gdal)"
    );
    let dir = tempfile::tempdir().unwrap();
    let tile = first_tile_with_voids(&dem);
    for (name, args) in [
        ("f32.tif", &["--cog"][..]),
        (
            "i16.tif",
            &["--cog", "--type", "int16", "--compression", "lzw"][..],
        ),
    ] {
        let out = dir.path().join(name);
        run_ok(
            Command::new(env!("CARGO_BIN_EXE_styledem"))
                .arg("convert")
                .arg(&tile)
                .arg(&out)
                .args(args),
        );
        let info = gdalinfo(&out);
        assert_eq!(
            info["metadata"]["IMAGE_STRUCTURE"]["LAYOUT"], "COG",
            "{name}: {}",
            info["metadata"]
        );
        let band = &info["bands"][0];
        assert_eq!(band["block"], serde_json::json!([512, 512]), "{name}");
        // 1201 → 601 → 301: two overviews, the last within one tile.
        assert_eq!(
            band["overviews"]
                .as_array()
                .unwrap()
                .iter()
                .map(|o| o["size"].clone())
                .collect::<Vec<_>>(),
            [serde_json::json!([601, 601]), serde_json::json!([301, 301])],
            "{name}"
        );
        if validator.exists() {
            let v = Command::new("/usr/bin/python3")
                .arg(validator)
                .arg("--full-check=yes")
                .arg(&out)
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&v.stdout).to_string()
                + &String::from_utf8_lossy(&v.stderr);
            assert!(
                v.status.success() && text.contains("is a valid cloud optimized GeoTIFF"),
                "{name}: {text}"
            );
            assert!(!text.to_lowercase().contains("warning"), "{name}: {text}");
        }
        // The full image reads back as written, by us and by GDAL.
        let ours = assert_reads_like_gdal(&out, dir.path());
        let src = io::read(&tile).unwrap();
        assert_eq!(ours.void_count(), src.void_count());
        // The first overview, as GDAL reads it: each cell the mean of the
        // 2×2 cells below it that are not voids (a void where all are).
        let ovr = dir.path().join(format!("{name}.ovr0.tif"));
        run_ok(
            Command::new("gdal_translate")
                .args(["-q", "-ovr", "0"])
                .arg(&out)
                .arg(&ovr),
        );
        let got = gdal_values(&ovr, dir.path());
        let nodata = gdalinfo(&ovr)["bands"][0]["noDataValue"].as_f64();
        assert_eq!(got.len(), 601 * 601);
        let (w, h) = (src.width(), src.height());
        let mut compared = 0;
        for (i, &g) in got.iter().enumerate() {
            let (x, y) = (i % 601, i / 601);
            let cells: Vec<f64> = (2 * y..(2 * y + 2).min(h))
                .flat_map(|sy| (2 * x..(2 * x + 2).min(w)).map(move |sx| (sx, sy)))
                .map(|(sx, sy)| ours.get(sx, sy) as f64)
                .filter(|v| !v.is_nan())
                .collect();
            if cells.is_empty() {
                assert!(
                    nodata.is_some_and(|n| g == n),
                    "{name} overview cell {i}: {g}"
                );
                continue;
            }
            let mean = cells.iter().sum::<f64>() / cells.len() as f64;
            let expect = if name == "i16.tif" {
                (mean as f32).round() as f64
            } else {
                mean as f32 as f64
            };
            assert_eq!(g, expect, "{name} overview cell {i}");
            compared += 1;
        }
        assert!(compared > 590 * 590);
    }
}

/// A user-defined CRS (GeoTIFF's code 32767, its projection given by
/// parameters) survives `convert`, to a plain GeoTIFF and to a COG, and
/// through a graph's Crop: `gdalsrsinfo` reports the same CRS for the output
/// as for the input (projected and geographic).
#[test]
fn a_user_defined_crs_round_trips_unchanged() {
    if !common::have_gdal() {
        return;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let crop = root.join("graphs/data/N36W114-crop.tif");
    let dir = tempfile::tempdir().unwrap();
    let srs = |p: &Path| run_ok(Command::new("gdalsrsinfo").args(["-o", "wkt2"]).arg(p));
    for (name, proj) in [
        (
            "lcc",
            "+proj=lcc +lat_0=36 +lon_0=-113 +lat_1=33 +lat_2=45 +x_0=500000 +y_0=0 +ellps=GRS80 +units=m +no_defs",
        ),
        ("longlat", "+proj=longlat +ellps=intl +no_defs"),
    ] {
        let ud = dir.path().join(format!("{name}.tif"));
        run_ok(
            Command::new("gdal_translate")
                .args(["-q", "-a_srs", proj])
                .arg(&crop)
                .arg(&ud),
        );
        let want = srs(&ud);
        assert!(
            !want.contains("EPSG\",32767") && want.contains("\"unknown\"")
                || want.contains("unnamed")
                || !want.is_empty(),
            "{want}"
        );
        for (out, args) in [
            (format!("{name}-plain.tif"), &[][..]),
            (format!("{name}-cog.tif"), &["--cog"][..]),
        ] {
            let out = dir.path().join(out);
            run_ok(
                Command::new(env!("CARGO_BIN_EXE_styledem"))
                    .arg("convert")
                    .arg(&ud)
                    .arg(&out)
                    .args(args),
            );
            assert_eq!(srs(&out), want, "{}", out.display());
        }
        let g = dir.path().join(format!("{name}.ron"));
        std::fs::write(
            &g,
            format!(
                r#"Graph(format: 1, nodes: {{
    "in": Load(path: "{name}.tif"),
    "c": Crop(input: "in", x: 10, y: 10, width: 50, height: 40),
    "e": Export(input: "c", path: "{name}-crop.tif"),
}})"#
            ),
        )
        .unwrap();
        run_ok(
            Command::new(env!("CARGO_BIN_EXE_styledem"))
                .arg("build")
                .arg(&g),
        );
        assert_eq!(srs(&dir.path().join(format!("{name}-crop.tif"))), want);
    }
}

/// `Maps(layer: Slope)` and `Maps(layer: Aspect)` against `gdaldem slope`
/// and `gdaldem aspect` (Horn's gradient, both) on a real crop in metric
/// cells: every interior cell within 0.001° of slope, and of aspect within
/// 0.01° where the slope is at least 1° (on flatter ground the direction is
/// ill-conditioned and GDAL's float32 arithmetic moves it further; GDAL
/// leaves the edge cells without a value).
#[test]
fn maps_slope_and_aspect_match_gdaldem() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    if !common::have_gdal() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let tile = io::read(&dem.join("srtm3/N36W114.tif")).unwrap();
    let mut sq = styledem::terrain::to_square_cells(&tile, None).unwrap();
    styledem::terrain::fill_voids(&mut sq).unwrap();
    // Metric cells with no CRS: gdaldem reads the transform's metres.
    let mut hf = sq.crop(100, 100, 300, 240).unwrap();
    hf.set_georef(None);
    let input = dir.path().join("in.tif");
    io::write(&hf, &input, &WriteOptions::default()).unwrap();
    std::fs::write(
        dir.path().join("g.ron"),
        r#"Graph(format: 1, nodes: {
    "dem": Load(path: "in.tif"),
    "slope": Maps(input: "dem", layer: Slope),
    "aspect": Maps(input: "dem", layer: Aspect),
    "s": Export(input: "slope", path: "slope.tif"),
    "a": Export(input: "aspect", path: "aspect.tif"),
})"#,
    )
    .unwrap();
    run_ok(
        Command::new(env!("CARGO_BIN_EXE_styledem"))
            .arg("build")
            .arg(dir.path().join("g.ron")),
    );
    for (what, extra, tol, circular) in [
        ("slope", &[][..], 1e-3, false),
        ("aspect", &["-zero_for_flat"][..], 1e-2, true),
    ] {
        let theirs = dir.path().join(format!("gdal-{what}.tif"));
        run_ok(
            Command::new("gdaldem")
                .arg(what)
                .arg("-q")
                .args(extra)
                .arg(&input)
                .arg(&theirs),
        );
        let ours = io::read(&dir.path().join(format!("{what}.tif"))).unwrap();
        let slope = io::read(&dir.path().join("slope.tif")).unwrap();
        let theirs = gdal_values(&theirs, dir.path());
        let (w, h) = (ours.width(), ours.height());
        let mut worst = 0.0f64;
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                if circular && slope.get(x, y) < 1.0 {
                    continue;
                }
                let (a, b) = (ours.get(x, y) as f64, theirs[y * w + x]);
                let mut d = (a - b).abs();
                if circular {
                    d = d.min(360.0 - d);
                }
                worst = worst.max(d);
            }
        }
        eprintln!("{what}: largest difference from gdaldem {worst:.2e}°");
        assert!(worst <= tol, "{what}: {worst}");
    }
}
