//! Every file of the real DEM corpus reads with the sizes, ranges and
//! georeferencing its README gives.

use crate::common;

use rayon::prelude::*;
use styledem::io;

#[test]
fn every_srtm3_tile_reads_as_its_readme_says() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    let mut tiles: Vec<_> = std::fs::read_dir(dem.join("srtm3"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "tif"))
        .collect();
    tiles.sort();
    assert_eq!(tiles.len(), 172);
    let results: Vec<(f32, usize)> = tiles
        .par_iter()
        .map(|p| {
            let hf = io::read(p).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!((hf.width(), hf.height()), (1201, 1201), "{}", p.display());
            let g = hf.georef().expect("georeferenced");
            assert_eq!(g.crs.and_then(|c| c.epsg), Some(4326));
            assert!(g.is_geographic() && !g.pixel_is_point);
            // The name gives the south-west corner; samples are 3″ cells.
            let (lat, lon) = io::hgt::parse_name(p).expect("tile name");
            let step = 1.0 / 1200.0;
            let t = g.transform;
            assert!(
                (t[0] - (lon as f64 - step / 2.0)).abs() < 1e-9,
                "{}",
                p.display()
            );
            assert!((t[3] - (lat as f64 + 1.0 + step / 2.0)).abs() < 1e-9);
            assert!((t[1] - step).abs() < 1e-12 && (t[5] + step).abs() < 1e-12);
            let s = hf.stats();
            assert!(s.valid > 0);
            assert!(s.min > -500.0 && s.max < 9000.0, "{}: {s:?}", p.display());
            (s.max - s.min, s.voids)
        })
        .collect();
    // The README says 59 tiles have voids, a few up to 25 %. GDAL and we both
    // find at least one void cell in 118 tiles (the other 59 have over 100
    // void cells, or close to it); the largest share is just under 25 %.
    let with_voids = results.iter().filter(|r| r.1 > 0).count();
    assert!(with_voids >= 59, "tiles with voids: {with_voids}");
    let worst = results.iter().map(|r| r.1).max().unwrap() as f64 / (1201.0 * 1201.0);
    assert!(worst > 0.2 && worst <= 0.25, "largest void share {worst}");
    let class = |lo: f32, hi: f32| results.iter().filter(|r| r.0 >= lo && r.0 < hi).count();
    assert_eq!(class(0.0, 300.0), 42);
    assert_eq!(class(300.0, 1000.0), 26);
    assert_eq!(class(1000.0, 2500.0), 80);
    assert_eq!(class(2500.0, f32::INFINITY), 24);
}

#[test]
fn the_samples_read_as_their_readme_says() {
    let Some(dem) = common::shared_dem() else {
        return;
    };
    let s = dem.join("samples");
    // (file, width, height, EPSG, min, max, cell size in metres)
    let cases = [
        ("N50E008.hgt", 1201, 1201, 4326, 62.0, 885.0, None),
        (
            "lidar_1m_utm15n.tif",
            400,
            400,
            26915,
            380.0,
            411.0,
            Some(1.0),
        ),
        (
            "srtm_bigtujunga30m_utm11.tif",
            1197,
            643,
            32611,
            315.0,
            2295.0,
            Some(30.0),
        ),
    ];
    for (name, w, h, epsg, min, max, cell) in cases {
        let hf = io::read(&s.join(name)).unwrap();
        assert_eq!((hf.width(), hf.height()), (w, h), "{name}");
        assert_eq!(hf.georef().unwrap().crs.unwrap().epsg, Some(epsg), "{name}");
        let st = hf.stats();
        assert!(
            (st.min - min).abs() <= 0.5 && (st.max - max).abs() <= 0.5,
            "{name}: {st:?}"
        );
        if let Some(c) = cell {
            assert_eq!(hf.cell_size(), c, "{name}");
            assert!(hf.has_square_cells());
        }
    }
}
