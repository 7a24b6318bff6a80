//! Tiled heightmaps for game engines: a heightfield cut into square tiles of
//! an engine's landscape sizes, all quantised to 16 bits over one shared
//! elevation range (so neighbouring tiles meet exactly), with a `world.json`
//! that says how to import them.
//!
//! - **Unreal** (World Partition / tiled landscape import): 16-bit grayscale
//!   PNG named `heightmap_x{X}_y{Y}.png`, sizes from Unreal's recommended
//!   landscape sizes (127 … 8129 samples); `world.json` gives the Landscape
//!   scale (X/Y: cell size in cm; Z: the range in Unreal's units, where
//!   Z scale 100 spans 512 m) and the Z location that puts code 0 at the
//!   lowest elevation.
//! - **Unity** (Terrain, Import Raw): 16-bit little-endian RAW ("Windows" byte
//!   order) named `heightmap_x{X}_y{Y}.raw`, sizes 2ⁿ + 1 (33 … 4097);
//!   `world.json` gives each terrain's size (width, length, height in metres)
//!   and its position.
//!
//! Adjacent tiles share their edge samples (tile size t, stride t − 1), as
//! both engines expect. A heightfield that does not fill the last row or
//! column of tiles is padded by repeating its edge; `world.json` records the
//! extent that holds data.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::heightfield::Heightfield;

/// The engine whose conventions the tiles follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Engine {
    Unreal,
    Unity,
}

/// Unreal's recommended landscape sizes (samples per side).
pub const UNREAL_SIZES: &[usize] = &[127, 253, 505, 1009, 2017, 4033, 8129];
/// Unity's heightmap resolutions.
pub const UNITY_SIZES: &[usize] = &[33, 65, 129, 257, 513, 1025, 2049, 4097];

impl Engine {
    pub fn default_size(self) -> usize {
        match self {
            Engine::Unreal => 1009,
            Engine::Unity => 1025,
        }
    }

    pub fn sizes(self) -> &'static [usize] {
        match self {
            Engine::Unreal => UNREAL_SIZES,
            Engine::Unity => UNITY_SIZES,
        }
    }

    fn extension(self) -> &'static str {
        match self {
            Engine::Unreal => "png",
            Engine::Unity => "raw",
        }
    }
}

/// How to tile (the `tiles` field of `Export`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TileSpec {
    pub engine: Engine,
    /// Samples per tile side (default: 1009 for Unreal, 1025 for Unity).
    #[serde(default)]
    pub size: Option<usize>,
    /// The shared elevation range of the 16-bit codes, in metres (default:
    /// the heightfield's own minimum and maximum).
    #[serde(default)]
    pub range: Option<(f32, f32)>,
}

impl TileSpec {
    pub fn size(&self) -> usize {
        self.size.unwrap_or(self.engine.default_size())
    }

    /// Checks the size and range; returns the field at fault and why.
    pub fn check(&self) -> std::result::Result<(), (&'static str, String)> {
        let s = self.size();
        if !self.engine.sizes().contains(&s) {
            return Err((
                "tiles",
                format!(
                    "{s} is not a {:?} tile size; use one of {:?}",
                    self.engine,
                    self.engine.sizes()
                ),
            ));
        }
        if let Some((lo, hi)) = self.range
            && !(lo.is_finite() && hi.is_finite() && hi > lo)
        {
            return Err((
                "tiles",
                format!("range ({lo}, {hi}) must be two numbers, low then high"),
            ));
        }
        Ok(())
    }
}

/// One tile file's name and bytes.
pub struct TileFile {
    pub name: String,
    pub bytes: Vec<u8>,
}

/// What `world.json` says.
#[derive(Debug, Clone, Serialize)]
pub struct World {
    pub format: &'static str,
    pub engine: Engine,
    pub tile_size: usize,
    pub tiles_x: usize,
    pub tiles_y: usize,
    /// File name pattern; X and Y count from the north-west corner.
    pub pattern: String,
    /// The tile files written, by name: the next export into the same
    /// directory removes those of them it no longer writes, and no others.
    pub files: Vec<String>,
    pub cell_size_m: f64,
    /// Metres of code 0 and code 65535, in every tile.
    pub min_m: f64,
    pub max_m: f64,
    /// The samples that hold data; the rest repeat the edge.
    pub data_width: usize,
    pub data_height: usize,
    /// Unreal: Landscape scale (cm) and the Z location (cm) that puts code 0
    /// at `min_m`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unreal: Option<UnrealImport>,
    /// Unity: each terrain's size in metres and the height of its base.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unity: Option<UnityImport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub georef: Option<crate::heightfield::GeoRef>,
}

#[derive(Debug, Clone, Serialize)]
pub struct UnrealImport {
    pub scale_x_cm: f64,
    pub scale_y_cm: f64,
    pub scale_z: f64,
    pub location_z_cm: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct UnityImport {
    pub terrain_width_m: f64,
    pub terrain_length_m: f64,
    pub terrain_height_m: f64,
    pub position_y_m: f64,
    pub byte_order: &'static str,
}

/// The tiles and `world.json` of `hf` (no voids).
pub fn tiles(hf: &Heightfield, spec: &TileSpec) -> Result<(Vec<TileFile>, World)> {
    if hf.void_count() > 0 {
        return Err(Error::parameter(
            "engine tiles cannot hold voids; fill them first (FillVoids)",
        ));
    }
    let t = spec.size();
    let step = t - 1;
    let (w, h) = (hf.width(), hf.height());
    let nx = (w.saturating_sub(1)).div_ceil(step).max(1);
    let ny = (h.saturating_sub(1)).div_ceil(step).max(1);
    let st = hf.stats();
    let (lo, hi) = spec.range.map_or((st.min as f64, st.max as f64), |(a, b)| {
        (a as f64, b as f64)
    });
    let span = (hi - lo).max(1e-6);
    let code = |z: f32| {
        ((z as f64 - lo) / span * 65535.0)
            .round()
            .clamp(0.0, 65535.0) as u16
    };
    let mut files = Vec::with_capacity(nx * ny);
    for ty in 0..ny {
        for tx in 0..nx {
            let mut codes = Vec::with_capacity(t * t);
            for y in 0..t {
                let sy = (ty * step + y).min(h - 1);
                for x in 0..t {
                    let sx = (tx * step + x).min(w - 1);
                    codes.push(code(hf.get(sx, sy)));
                }
            }
            let name = format!("heightmap_x{tx}_y{ty}.{}", spec.engine.extension());
            let bytes = match spec.engine {
                Engine::Unity => codes.iter().flat_map(|c| c.to_le_bytes()).collect(),
                Engine::Unreal => png16(&codes, t, &name)?,
            };
            files.push(TileFile { name, bytes });
        }
    }
    let cell = hf.cell_size();
    let range = hi - lo;
    let world = World {
        format: "styledem-engine-tiles",
        engine: spec.engine,
        tile_size: t,
        tiles_x: nx,
        tiles_y: ny,
        pattern: format!("heightmap_x{{X}}_y{{Y}}.{}", spec.engine.extension()),
        files: files.iter().map(|f| f.name.clone()).collect(),
        cell_size_m: cell,
        min_m: lo,
        max_m: hi,
        data_width: w,
        data_height: h,
        unreal: (spec.engine == Engine::Unreal).then(|| {
            // Unreal: height (cm) = (code − 32768) · scale_z / 128.
            let scale_z = range * 100.0 * 128.0 / 65535.0;
            UnrealImport {
                scale_x_cm: cell * 100.0,
                scale_y_cm: cell * 100.0,
                scale_z,
                location_z_cm: lo * 100.0 + 32768.0 * scale_z / 128.0,
            }
        }),
        unity: (spec.engine == Engine::Unity).then_some(UnityImport {
            terrain_width_m: step as f64 * cell,
            terrain_length_m: step as f64 * cell,
            terrain_height_m: range,
            position_y_m: lo,
            byte_order: "Windows (little-endian)",
        }),
        georef: hf.georef().copied(),
    };
    Ok((files, world))
}

fn png16(codes: &[u16], t: usize, name: &str) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    super::png16::encode(&mut out, codes, t, t, std::path::Path::new(name))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: usize, h: usize) -> Heightfield {
        let data = (0..w * h).map(|i| ((i % w) + 2 * (i / w)) as f32).collect();
        Heightfield::new(w, h, data, 30.0).unwrap()
    }

    #[test]
    fn tiles_share_edges_and_one_range() {
        let hf = ramp(200, 130);
        let spec = TileSpec {
            engine: Engine::Unity,
            size: Some(65),
            range: None,
        };
        let (files, world) = tiles(&hf, &spec).unwrap();
        // 199 / 64 → 4 tiles across, 129 / 64 → 3 down (the last padded).
        assert_eq!((world.tiles_x, world.tiles_y), (4, 3));
        assert_eq!(files.len(), 12);
        let code = |f: &TileFile, x: usize, y: usize| {
            let i = 2 * (y * 65 + x);
            u16::from_le_bytes([f.bytes[i], f.bytes[i + 1]])
        };
        let (a, b) = (&files[0], &files[1]);
        for y in 0..65 {
            assert_eq!(code(a, 64, y), code(b, 0, y), "shared edge at row {y}");
        }
        // One range: the lowest cell is 0 and the highest 65535, anywhere.
        assert_eq!(code(a, 0, 0), 0);
        let last = &files[3 * 4 - 1];
        // Tile (3, 2) covers x 192.., y 128..: cell (199, 129) is the maximum.
        assert_eq!(code(last, 7, 1), 65535);
        // Padding repeats the edge.
        assert_eq!(code(last, 20, 1), 65535);
        assert_eq!(world.unity.as_ref().unwrap().terrain_height_m, 457.0);
    }

    #[test]
    fn unreal_tiles_are_16_bit_pngs_with_the_import_scale() {
        let hf = ramp(300, 300);
        let spec = TileSpec {
            engine: Engine::Unreal,
            size: Some(127),
            range: Some((0.0, 1024.0)),
        };
        let (files, world) = tiles(&hf, &spec).unwrap();
        assert_eq!((world.tiles_x, world.tiles_y), (3, 3));
        let dec = png::Decoder::new(std::io::Cursor::new(&files[0].bytes));
        let reader = dec.read_info().unwrap();
        let info = reader.info();
        assert_eq!((info.width, info.height), (127, 127));
        assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
        let u = world.unreal.unwrap();
        // 1024 m over 65535 codes: Z scale 200 (512 m per 100).
        assert!((u.scale_z - 1024.0 * 12800.0 / 65535.0).abs() < 1e-9);
        assert_eq!(u.scale_x_cm, 3000.0);
        assert!(spec.check().is_ok());
        let bad = TileSpec {
            size: Some(1000),
            ..spec
        };
        assert!(bad.check().unwrap_err().1.contains("1009"));
    }
}
