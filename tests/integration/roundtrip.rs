//! Round trips through every format keep values and georeferencing.

use crate::common;

use std::path::Path;

use styledem::heightfield::{Crs, GeoRef, Heightfield};
use styledem::io::{self, Compression, SampleType, WriteOptions};

fn terrain(w: usize, h: usize, geo: GeoRef) -> Heightfield {
    let data = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            400.0 + 300.0 * (x * 0.07).sin() * (y * 0.05).cos() + 0.37 * x - 0.11 * y
        })
        .collect();
    Heightfield::new(w, h, data, 30.0)
        .unwrap()
        .with_georef(Some(geo))
}

fn utm() -> GeoRef {
    GeoRef {
        crs: Some(Crs::from_epsg(32611)),
        transform: [376313.5, 30.0, 0.0, 3807917.25, 0.0, -30.0],
        pixel_is_point: false,
        geokeys: None,
    }
}

fn assert_georef_eq(a: &Heightfield, b: &Heightfield) {
    let (ga, gb) = (a.georef().unwrap(), b.georef().unwrap());
    assert_eq!(ga.crs, gb.crs);
    assert_eq!(ga.pixel_is_point, gb.pixel_is_point);
    for (x, y) in ga.transform.iter().zip(gb.transform) {
        assert!((x - y).abs() <= 1e-9 * x.abs().max(1.0), "{x} vs {y}");
    }
    assert!((a.cell_size() - b.cell_size()).abs() < 1e-9);
}

fn roundtrip(hf: &Heightfield, path: &Path, opts: &WriteOptions) -> Heightfield {
    io::write(hf, path, opts).unwrap();
    io::read(path).unwrap()
}

#[test]
fn geotiff_float32_is_exact_for_every_compression() {
    let dir = tempfile::tempdir().unwrap();
    let hf = terrain(301, 173, utm());
    for c in [Compression::None, Compression::Deflate, Compression::Lzw] {
        let back = roundtrip(
            &hf,
            &dir.path().join("a.tif"),
            &WriteOptions {
                sample_type: SampleType::Float32,
                compression: c,
                ..Default::default()
            },
        );
        assert_eq!(back.data(), hf.data(), "{c:?}");
        assert_georef_eq(&hf, &back);
    }
}

#[test]
fn geotiff_int16_is_exact_on_whole_metres() {
    let dir = tempfile::tempdir().unwrap();
    let mut hf = terrain(257, 129, utm());
    hf.data_mut()
        .iter_mut()
        .for_each(|v| *v = v.round() - 900.0);
    for c in [Compression::None, Compression::Deflate, Compression::Lzw] {
        let back = roundtrip(
            &hf,
            &dir.path().join("a.tif"),
            &WriteOptions {
                sample_type: SampleType::Int16,
                compression: c,
                ..Default::default()
            },
        );
        assert_eq!(back.data(), hf.data(), "{c:?}");
        assert_georef_eq(&hf, &back);
    }
}

#[test]
fn geotiff_keeps_voids_geographic_crs_and_pixel_is_point() {
    let dir = tempfile::tempdir().unwrap();
    let geo = GeoRef {
        crs: Some(Crs::from_epsg(4326)),
        transform: [-112.0, 1.0 / 1200.0, 0.0, 37.0, 0.0, -1.0 / 1200.0],
        pixel_is_point: true,
        geokeys: None,
    };
    let mut hf = terrain(64, 48, geo);
    hf.set_cell_size(hf.ground_cell_size().1);
    let mut mask = vec![false; 64 * 48];
    mask[5] = true;
    mask[700] = true;
    let hf = hf.with_voids(mask.clone()).unwrap();
    for t in [SampleType::Float32, SampleType::Int16] {
        let back = roundtrip(
            &hf,
            &dir.path().join("v.tif"),
            &WriteOptions {
                sample_type: t,
                compression: Compression::Deflate,
                ..Default::default()
            },
        );
        assert_eq!(back.voids().unwrap(), &mask[..]);
        assert_georef_eq(&hf, &back);
    }
}

#[test]
fn rotated_transform_round_trips_through_model_transformation() {
    let dir = tempfile::tempdir().unwrap();
    let geo = GeoRef {
        crs: Some(Crs::from_epsg(32633)),
        transform: [500000.0, 10.0, 2.0, 6000000.0, 2.0, -10.0],
        pixel_is_point: false,
        geokeys: None,
    };
    let hf = terrain(20, 10, geo.clone());
    let back = roundtrip(&hf, &dir.path().join("r.tif"), &WriteOptions::default());
    assert_eq!(back.georef().unwrap().transform, geo.transform);
}

#[test]
fn ascii_grid_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let mut hf = terrain(97, 61, utm());
    let mut mask = vec![false; 97 * 61];
    mask[100] = true;
    hf = hf.with_voids(mask.clone()).unwrap();
    let back = roundtrip(&hf, &dir.path().join("a.asc"), &WriteOptions::default());
    for (a, b) in hf.data().iter().zip(back.data()) {
        assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
    }
    assert_eq!(back.voids().unwrap(), &mask[..]);
    let (ga, gb) = (hf.georef().unwrap(), back.georef().unwrap());
    assert_eq!(ga.transform, gb.transform);
}

/// The largest difference between two grids' heights.
fn worst_difference(a: &Heightfield, b: &Heightfield) -> f64 {
    a.data()
        .iter()
        .zip(b.data())
        .map(|(x, y)| (*x as f64 - *y as f64).abs())
        .fold(0.0, f64::max)
}

#[test]
fn png16_and_raw_are_within_one_quantisation_step() {
    let dir = tempfile::tempdir().unwrap();
    let hf = terrain(211, 97, utm());
    let s = hf.stats();
    let step = (s.max - s.min) as f64 / 65535.0;
    for name in ["h.png", "h.r16", "h.raw"] {
        let path = dir.path().join(name);
        let back = roundtrip(&hf, &path, &WriteOptions::default());
        assert_eq!((back.width(), back.height()), (211, 97));
        let worst = worst_difference(&hf, &back);
        assert!(
            worst <= step * 0.5 + 1e-4,
            "{name}: worst {worst} step {step}"
        );
        assert_georef_eq(&hf, &back);
        assert!(io::sidecar::sidecar_path(&path).exists());
    }
}

/// A 16-bit heightmap alone does not say what its codes are in metres or how
/// large its cells are: without its sidecar it is refused, naming what is
/// missing, unless the reader states both (then they hold; stated values also
/// replace a sidecar's).
#[test]
fn heightmaps_without_a_sidecar_need_their_range_and_cell_size_stated() {
    use io::sidecar::Stated;
    let dir = tempfile::tempdir().unwrap();
    let hf = terrain(64, 64, utm());
    let s = hf.stats();
    for name in ["h.png", "h.r16"] {
        let path = dir.path().join(name);
        io::write(&hf, &path, &WriteOptions::default()).unwrap();
        std::fs::remove_file(io::sidecar::sidecar_path(&path)).unwrap();
        let e = io::read(&path).unwrap_err().to_string();
        assert!(
            e.contains(name)
                && e.contains("no sidecar")
                && e.contains("lowest and highest codes and its cell size")
                && e.contains("range"),
            "{e}"
        );
        let only_range = Stated {
            range: Some((s.min as f64, s.max as f64)),
            cell_size: None,
        };
        let e = io::read_with(&path, &only_range).unwrap_err().to_string();
        assert!(e.contains("says its cell size"), "{e}");
        let stated = Stated {
            cell_size: Some(30.0),
            ..only_range
        };
        let back = io::read_with(&path, &stated).unwrap();
        assert_eq!(back.cell_size(), 30.0);
        let step = (s.max - s.min) as f64 / 65535.0;
        let worst = worst_difference(&hf, &back);
        assert!(worst <= step + 1e-3, "{name}: {worst}");
        // A range that is not one is refused, not read.
        let e = io::read_with(
            &path,
            &Stated {
                range: Some((10.0, 10.0)),
                cell_size: Some(30.0),
            },
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("the first lower"), "{e}");
    }
}

/// A damaged deflate chunk is refused, never read as other heights: every
/// one of 300 single-byte changes inside the compressed data gives an
/// error or exactly the heights written (the zlib checksum is verified).
#[test]
fn damaged_deflate_data_is_refused_not_read_as_other_heights() {
    let dir = tempfile::tempdir().unwrap();
    let hf = terrain(120, 90, utm());
    let path = dir.path().join("d.tif");
    io::write(&hf, &path, &WriteOptions::default()).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let mut d = tiff::decoder::Decoder::new(std::io::Cursor::new(&bytes)).unwrap();
    let offsets = d.get_tag_u64_vec(tiff::tags::Tag::StripOffsets).unwrap();
    let counts = d.get_tag_u64_vec(tiff::tags::Tag::StripByteCounts).unwrap();
    let ranges: Vec<(usize, usize)> = offsets
        .iter()
        .zip(&counts)
        .map(|(&o, &c)| (o as usize, c as usize))
        .collect();
    let total: usize = ranges.iter().map(|r| r.1).sum();
    let (mut refused, mut same) = (0, 0);
    for k in 0..300usize {
        // A position inside the chunks' bytes, spread over all of them.
        let mut at = (k * 7919) % total;
        let (start, _) = ranges
            .iter()
            .find(|&&(_, c)| {
                if at < c {
                    true
                } else {
                    at -= c;
                    false
                }
            })
            .unwrap();
        let mut m = bytes.clone();
        m[start + at] ^= 1 << (k % 8);
        match io::geotiff::read_bytes(&m, &path) {
            Err(e) => {
                assert!(e.to_string().contains("d.tif"), "{e}");
                refused += 1;
            }
            Ok(back) => {
                assert!(
                    back.data() == hf.data(),
                    "mutation {k} read as other heights"
                );
                same += 1;
            }
        }
    }
    assert!(refused > 250, "{refused} refused, {same} unchanged");
}

#[test]
fn formats_that_cannot_hold_voids_refuse_them() {
    let dir = tempfile::tempdir().unwrap();
    let mut mask = vec![false; 16];
    mask[3] = true;
    let hf = Heightfield::filled(4, 4, 1.0, 1.0)
        .unwrap()
        .with_voids(mask)
        .unwrap();
    let path = dir.path().join("v.png");
    let err = io::write(&hf, &path, &WriteOptions::default()).unwrap_err();
    assert!(err.to_string().contains("void"), "{err}");
    assert!(!path.exists(), "nothing is written on error");
}

/// Infinite heights are refused on both sides, naming the file and the
/// first such cell: read, they would pass as data; written, nothing is.
#[test]
fn infinite_heights_are_refused_reading_and_writing() {
    let dir = tempfile::tempdir().unwrap();
    let grid = dir.path().join("inf.asc");
    std::fs::write(
        &grid,
        "ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 30\n1 2 3\n4 -inf 6\n",
    )
    .unwrap();
    let err = io::read(&grid).unwrap_err().to_string();
    assert!(err.contains("inf.asc") && err.contains("infinite"), "{err}");
    assert!(err.contains("column 1, row 1"), "{err}");
    let mut data = vec![1.0f32; 16];
    data[5] = f32::INFINITY;
    let hf = Heightfield::new(4, 4, data, 30.0).unwrap();
    for name in ["o.tif", "o.asc", "o.png"] {
        let path = dir.path().join(name);
        let err = io::write(&hf, &path, &WriteOptions::default()).unwrap_err();
        assert!(err.to_string().contains("infinite"), "{name}: {err}");
        assert!(!path.exists(), "{name}: nothing is written on error");
    }
}

#[test]
fn hgt_round_trips_a_real_tile() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    let src = dem.join("samples/N50E008.hgt");
    let hf = io::read(&src).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("N50E008.hgt");
    io::write(&hf, &out, &WriteOptions::default()).unwrap();
    assert_eq!(std::fs::read(&src).unwrap(), std::fs::read(&out).unwrap());
    // And through GeoTIFF int16 back to .hgt, byte for byte.
    let tif = dir.path().join("t.tif");
    let back = roundtrip(
        &hf,
        &tif,
        &WriteOptions {
            sample_type: SampleType::Int16,
            compression: Compression::Deflate,
            ..Default::default()
        },
    );
    io::write(&back, &out, &WriteOptions::default()).unwrap();
    assert_eq!(std::fs::read(&src).unwrap(), std::fs::read(&out).unwrap());
}

#[test]
fn failed_write_keeps_the_previous_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("N10E010.hgt");
    std::fs::write(&path, b"previous").unwrap();
    let hf = Heightfield::filled(10, 10, 1.0, 1.0).unwrap();
    assert!(io::write(&hf, &path, &WriteOptions::default()).is_err());
    assert_eq!(std::fs::read(&path).unwrap(), b"previous");
    let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(leftovers.len(), 1, "no temporary file is left behind");
}

#[test]
fn srtm1_hgt_tiles_round_trip_with_their_position() {
    let dir = tempfile::tempdir().unwrap();
    let step = 1.0 / 3600.0;
    let geo = GeoRef {
        crs: Some(Crs::from_epsg(4326)),
        transform: [20.0 - step / 2.0, step, 0.0, -9.0 + step / 2.0, 0.0, -step],
        pixel_is_point: false,
        geokeys: None,
    };
    let mut hf = terrain(3601, 3601, geo.clone());
    hf.data_mut().iter_mut().for_each(|v| *v = v.round());
    let path = dir.path().join("S10E020.hgt");
    io::write(&hf, &path, &WriteOptions::default()).unwrap();
    assert_eq!(std::fs::metadata(&path).unwrap().len(), 3601 * 3601 * 2);
    let back = io::read(&path).unwrap();
    assert_eq!(back.data(), hf.data());
    assert_eq!(back.georef().unwrap().transform, geo.transform);
    let (_, dy) = back.ground_cell_size();
    assert!((dy - 30.7).abs() < 0.2, "{dy}");
}

#[test]
fn geotiff_without_georeferencing_keeps_its_cell_size() {
    // Sketches and sampled terrains have no place, but they have a cell size.
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("local.tif");
    let hf = styledem::Heightfield::new(4, 3, (0..12).map(|v| v as f32).collect(), 540.0).unwrap();
    styledem::io::write(&hf, &path, &styledem::io::WriteOptions::default()).unwrap();
    let back = styledem::io::read(&path).unwrap();
    assert_eq!(back.cell_size(), 540.0);
    assert_eq!(back.data(), hf.data());
    let g = back.georef().unwrap();
    assert!(g.crs.is_none());
    assert_eq!(g.transform, [0.0, 540.0, 0.0, 1620.0, 0.0, -540.0]);
}
