//! Agreement with GDAL: what we read equals what GDAL reads, for the corpus and
//! for every layout GDAL can write; what we write, GDAL reads back with the
//! same values and georeferencing.

mod common;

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
    let mut g = *up.georef().unwrap();
    g.transform[3] = 35.99;
    g.transform[5] = -g.transform[5];
    up.set_georef(Some(g));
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
