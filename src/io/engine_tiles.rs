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
//! - **Unity** (Terrain, Import Raw; Terrain Toolbox batch import): 16-bit
//!   little-endian RAW ("Windows" byte order), south row first (Unity's
//!   importer puts a file's first row at z = 0, the south edge, unless "Flip
//!   Vertically" is ticked), named `heightmap_{X}_{Z}.raw` with X counted
//!   eastward and Z northward from the south-west tile (the Toolbox's
//!   `_X_Z` suffix), sizes 2ⁿ + 1 (33 … 4097); `world.json` gives each
//!   terrain's size (width, length, height in metres) and each tile's
//!   position.
//!
//! - **Masks** (`kind: Mask`: a derived layer such as slope or wetness, for
//!   Unreal's weight layers and Unity's splat maps): 8-bit (or 16-bit)
//!   grayscale PNG, north row first for both engines (images are top row
//!   first in both), named as the engine's heightmaps with the mask's name
//!   for `heightmap`, the codes spanning the layer's range.
//!
//! `world.json` lists every tile with its grid indices and where it goes in
//! the engine's world: Unreal's Landscape location in centimetres (X east,
//! Y south, from the north-west corner), Unity's Terrain position in metres
//! (x east, z north, from the south-west corner).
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
}

/// How to tile (the `tiles` field of `Export`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TileSpec {
    pub engine: Engine,
    /// Samples per tile side (default: 1009 for Unreal, 1025 for Unity).
    #[serde(default)]
    pub size: Option<usize>,
    /// The shared range of the codes, in metres for a heightmap, the
    /// layer's unit for a mask (default: the input's own minimum and
    /// maximum).
    #[serde(default)]
    pub range: Option<(f32, f32)>,
    /// A heightmap (default) or a mask.
    #[serde(default)]
    pub kind: TileKind,
    /// A mask's bits per sample: 8 (default) or 16. Heightmaps are 16-bit.
    #[serde(default)]
    pub bits: Option<u8>,
    /// The files' name before `_x…`: `heightmap` for a heightmap, `mask`
    /// for a mask unless given (letters, digits, `-` and `_`).
    #[serde(default)]
    pub name: Option<String>,
}

/// What the tiles hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum TileKind {
    /// Heights, for the engine's heightmap import.
    #[default]
    Heightmap,
    /// A layer in 0…(2^bits − 1) grayscale PNGs, for weight layers and
    /// splat maps.
    Mask,
}

impl TileSpec {
    /// A heightmap of `engine`'s default size over the input's range.
    pub fn plain(engine: Engine) -> TileSpec {
        TileSpec {
            engine,
            size: None,
            range: None,
            kind: TileKind::Heightmap,
            bits: None,
            name: None,
        }
    }

    pub fn size(&self) -> usize {
        self.size.unwrap_or(self.engine.default_size())
    }

    /// The files' name before the tile indices.
    pub fn name(&self) -> &str {
        match (&self.name, self.kind) {
            (Some(n), _) => n,
            (None, TileKind::Heightmap) => "heightmap",
            (None, TileKind::Mask) => "mask",
        }
    }

    /// Bits per sample.
    pub fn bits(&self) -> u8 {
        self.bits.unwrap_or(match self.kind {
            TileKind::Heightmap => 16,
            TileKind::Mask => 8,
        })
    }

    /// The file name of tile (`x`, `row`), `row` counted from the north,
    /// among `rows` rows.
    pub fn file_name(&self, x: usize, row: usize, rows: usize) -> String {
        let name = self.name();
        match (self.engine, self.kind) {
            (Engine::Unreal, _) => format!("{name}_x{x}_y{row}.png"),
            (Engine::Unity, TileKind::Heightmap) => format!("{name}_{x}_{}.raw", rows - 1 - row),
            (Engine::Unity, TileKind::Mask) => format!("{name}_{x}_{}.png", rows - 1 - row),
        }
    }

    /// Whether `file` is one this spec could write (any indices).
    pub fn is_file_name(&self, file: &str) -> bool {
        let num = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
        let Some(rest) = file
            .strip_prefix(self.name())
            .and_then(|r| r.strip_prefix('_'))
        else {
            return false;
        };
        let ext = match (self.engine, self.kind) {
            (Engine::Unity, TileKind::Heightmap) => ".raw",
            _ => ".png",
        };
        let Some(stem) = rest.strip_suffix(ext) else {
            return false;
        };
        match self.engine {
            Engine::Unreal => stem
                .strip_prefix('x')
                .and_then(|s| s.split_once("_y"))
                .is_some_and(|(a, b)| num(a) && num(b)),
            Engine::Unity => stem.split_once('_').is_some_and(|(a, b)| num(a) && num(b)),
        }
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
        match (self.kind, self.bits()) {
            (TileKind::Heightmap, 16) | (TileKind::Mask, 8 | 16) => {}
            (TileKind::Heightmap, b) => {
                return Err(("tiles", format!("heightmap tiles are 16-bit, not {b}-bit")));
            }
            (TileKind::Mask, b) => {
                return Err(("tiles", format!("mask tiles are 8- or 16-bit, not {b}-bit")));
            }
        }
        let name = self.name();
        if name.is_empty()
            || !name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        {
            return Err((
                "tiles",
                format!("name {name:?} must be letters, digits, '-' and '_'"),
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
    pub kind: TileKind,
    pub bits: u8,
    pub tile_size: usize,
    pub tiles_x: usize,
    pub tiles_y: usize,
    /// File name pattern: Unreal's X and Y count from the north-west
    /// corner, Unity's X and Z from the south-west.
    pub pattern: String,
    /// Every tile: its file, indices and place in the engine's world.
    pub tiles: Vec<TilePlacement>,
    /// The tile files written, by name: the next export into the same
    /// directory removes those of them it no longer writes, and no others.
    pub files: Vec<String>,
    pub cell_size_m: f64,
    /// The values of code 0 and the top code (65535, or 255 for an 8-bit
    /// mask), in every tile: metres for a heightmap, the layer's unit for a
    /// mask.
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

/// One tile of `world.json`.
#[derive(Debug, Clone, Serialize)]
pub struct TilePlacement {
    pub file: String,
    /// Column, counted eastward from 0.
    pub x: usize,
    /// Unreal: row, counted southward from the north edge.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y: Option<usize>,
    /// Unity: row, counted northward from the south edge.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub z: Option<usize>,
    /// Unreal: the Landscape's location (X, Y, Z), cm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub location_cm: Option<[f64; 3]>,
    /// Unity: the Terrain's position (x, y, z), m: its south-west corner.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position_m: Option<[f64; 3]>,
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
    let top = ((1u32 << spec.bits()) - 1) as f64;
    let code = |z: f32| ((z as f64 - lo) / span * top).round().clamp(0.0, top) as u16;
    let mask = spec.kind == TileKind::Mask;
    let cell = hf.cell_size();
    let range = hi - lo;
    let location_z_cm = lo * 100.0 + 32768.0 * unreal_scale_z(range) / 128.0;
    let extent = step as f64 * cell;
    // Each tile on a thread of its own (encoding dominates), collected in
    // tile order: the same files whatever the thread count.
    use rayon::prelude::*;
    let made: Vec<Result<(TileFile, TilePlacement)>> = (0..nx * ny)
        .into_par_iter()
        .map(|i| {
            let (tx, ty) = (i % nx, i / nx);
            let mut codes = Vec::with_capacity(t * t);
            for y in 0..t {
                // Unity's RAW heightmaps start at the tile's south edge.
                let y = match (spec.engine, spec.kind) {
                    (Engine::Unity, TileKind::Heightmap) => t - 1 - y,
                    _ => y,
                };
                let sy = (ty * step + y).min(h - 1);
                for x in 0..t {
                    let sx = (tx * step + x).min(w - 1);
                    codes.push(code(hf.get(sx, sy)));
                }
            }
            let name = spec.file_name(tx, ty, ny);
            let place = match spec.engine {
                Engine::Unreal => TilePlacement {
                    file: String::new(),
                    x: tx,
                    y: Some(ty),
                    z: None,
                    location_cm: Some([
                        tx as f64 * extent * 100.0,
                        ty as f64 * extent * 100.0,
                        location_z_cm,
                    ]),
                    position_m: None,
                },
                Engine::Unity => {
                    let tz = ny - 1 - ty;
                    TilePlacement {
                        file: String::new(),
                        x: tx,
                        y: None,
                        z: Some(tz),
                        location_cm: None,
                        position_m: Some([tx as f64 * extent, lo, tz as f64 * extent]),
                    }
                }
            };
            let bytes = match (spec.engine, spec.kind, spec.bits()) {
                (Engine::Unity, TileKind::Heightmap, _) => {
                    codes.iter().flat_map(|c| c.to_le_bytes()).collect()
                }
                (_, _, 8) => png8(&codes, t, &name)?,
                _ => png16(&codes, t, &name)?,
            };
            Ok((
                TileFile {
                    name: name.clone(),
                    bytes,
                },
                TilePlacement {
                    file: name,
                    ..place
                },
            ))
        })
        .collect();
    let mut files = Vec::with_capacity(nx * ny);
    let mut placed = Vec::with_capacity(nx * ny);
    for m in made {
        let (f, p) = m?;
        files.push(f);
        placed.push(p);
    }
    let world = World {
        format: "styledem-engine-tiles",
        engine: spec.engine,
        tile_size: t,
        tiles_x: nx,
        tiles_y: ny,
        kind: spec.kind,
        bits: spec.bits(),
        pattern: match (spec.engine, spec.kind) {
            (Engine::Unreal, _) => format!("{}_x{{X}}_y{{Y}}.png", spec.name()),
            (Engine::Unity, TileKind::Heightmap) => format!("{}_{{X}}_{{Z}}.raw", spec.name()),
            (Engine::Unity, TileKind::Mask) => format!("{}_{{X}}_{{Z}}.png", spec.name()),
        },
        files: files.iter().map(|f| f.name.clone()).collect(),
        tiles: placed,
        cell_size_m: cell,
        min_m: lo,
        max_m: hi,
        data_width: w,
        data_height: h,
        unreal: (spec.engine == Engine::Unreal && !mask).then(|| UnrealImport {
            scale_x_cm: cell * 100.0,
            scale_y_cm: cell * 100.0,
            scale_z: unreal_scale_z(range),
            location_z_cm,
        }),
        unity: (spec.engine == Engine::Unity && !mask).then_some(UnityImport {
            terrain_width_m: step as f64 * cell,
            terrain_length_m: step as f64 * cell,
            terrain_height_m: range,
            position_y_m: lo,
            byte_order: "Windows (little-endian)",
        }),
        georef: hf.georef().cloned(),
    };
    Ok((files, world))
}

/// Unreal's Landscape Z scale for `range` metres over the 16-bit codes:
/// height (cm) = (code − 32768) · scale_z / 128 + location Z.
fn unreal_scale_z(range: f64) -> f64 {
    range * 100.0 * 128.0 / 65535.0
}

/// An 8-bit grayscale PNG of `codes` (each ≤ 255), `t`×`t`.
fn png8(codes: &[u16], t: usize, name: &str) -> Result<Vec<u8>> {
    let path = std::path::Path::new(name);
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, t as u32, t as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let bytes: Vec<u8> = codes.iter().map(|&c| c.min(255) as u8).collect();
    let mut w = enc
        .write_header()
        .map_err(|e| Error::encode(path, e.to_string()))?;
    w.write_image_data(&bytes)
        .map_err(|e| Error::encode(path, e.to_string()))?;
    w.finish().map_err(|e| Error::encode(path, e.to_string()))?;
    Ok(out)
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
            ..TileSpec::plain(Engine::Unreal)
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
        // Unity's rows run south to north: the north-west cell is the last
        // row's first.
        assert_eq!(code(a, 0, 64), 0);
        let last = &files[3 * 4 - 1];
        // The south-east tile covers x 192.., y 128..: cell (199, 129) is the
        // maximum, on its row 64 − 1 from the south.
        assert_eq!(last.name, "heightmap_3_0.raw");
        assert_eq!(code(last, 7, 63), 65535);
        // Padding repeats the edge.
        assert_eq!(code(last, 20, 63), 65535);
        assert_eq!(world.unity.as_ref().unwrap().terrain_height_m, 457.0);
    }

    #[test]
    fn unreal_tiles_are_16_bit_pngs_with_the_import_scale() {
        let hf = ramp(300, 300);
        let spec = TileSpec {
            engine: Engine::Unreal,
            size: Some(127),
            range: Some((0.0, 1024.0)),
            ..TileSpec::plain(Engine::Unreal)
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

    /// Reads the tiles back as each engine's importer places them, by the
    /// rules its documentation and editor code state, and checks that every
    /// sample lands where the heightfield has it, at its height:
    /// - Unreal: PNG row r at Landscape Y = location Y + r · scale Y (Y grows
    ///   southward), column c at X = location X + c · scale X; height (cm) =
    ///   (code − 32768) · scale Z / 128 + location Z;
    /// - Unity (Import Raw, Flip Vertically off): file row r at z = r · cell
    ///   from the terrain's position (z grows northward), column c at
    ///   x = c · cell; height (m) = position y + code / 65535 · terrain height;
    ///   the Toolbox's batch import puts the file ending `_X_Z` at grid
    ///   column X, row Z (from the south).
    #[test]
    fn engines_import_every_sample_where_the_heightfield_has_it() {
        let (w, h) = (150, 100);
        let hf = Heightfield::new(
            w,
            h,
            (0..w * h)
                .map(|i| ((i % w) * 3 + (i / w) * 7 % 100) as f32)
                .collect(),
            30.0,
        )
        .unwrap();
        for engine in [Engine::Unreal, Engine::Unity] {
            let spec = TileSpec {
                engine,
                size: Some(if engine == Engine::Unreal { 127 } else { 65 }),
                range: None,
                ..TileSpec::plain(Engine::Unreal)
            };
            let (files, world) = tiles(&hf, &spec).unwrap();
            let t = world.tile_size;
            let q = (world.max_m - world.min_m) / 65535.0;
            // Heights placed, by world position in cells: (east, north).
            let mut seen = std::collections::HashMap::new();
            for place in &world.tiles {
                let f = files.iter().find(|f| f.name == place.file).unwrap();
                let codes: Vec<u16> = match engine {
                    Engine::Unity => f
                        .bytes
                        .chunks_exact(2)
                        .map(|b| u16::from_le_bytes([b[0], b[1]]))
                        .collect(),
                    Engine::Unreal => {
                        let mut r = png::Decoder::new(std::io::Cursor::new(&f.bytes))
                            .read_info()
                            .unwrap();
                        let mut buf = vec![0; r.output_buffer_size().unwrap()];
                        r.next_frame(&mut buf).unwrap();
                        buf.chunks_exact(2)
                            .map(|b| u16::from_be_bytes([b[0], b[1]]))
                            .collect()
                    }
                };
                for r in 0..t {
                    for c in 0..t {
                        let code = codes[r * t + c] as f64;
                        let (east_m, north_m, z_m) = match engine {
                            Engine::Unreal => {
                                let u = world.unreal.as_ref().unwrap();
                                let [lx, ly, lz] = place.location_cm.unwrap();
                                let x = lx + c as f64 * u.scale_x_cm;
                                let y = ly + r as f64 * u.scale_y_cm;
                                let z = (code - 32768.0) * u.scale_z / 128.0 + lz;
                                (x / 100.0, -y / 100.0, z / 100.0)
                            }
                            Engine::Unity => {
                                let u = world.unity.as_ref().unwrap();
                                let [px, py, pz] = place.position_m.unwrap();
                                let cell = u.terrain_width_m / (t - 1) as f64;
                                let z = py + code / 65535.0 * u.terrain_height_m;
                                (px + c as f64 * cell, pz + r as f64 * cell, z)
                            }
                        };
                        let key = (
                            (east_m / 30.0).round() as i64,
                            (north_m / 30.0).round() as i64,
                        );
                        if let Some(&prev) = seen.get(&key) {
                            let d: f64 = prev - z_m;
                            assert!(d.abs() < 1e-6, "{engine:?}: tiles disagree at {key:?}");
                        }
                        seen.insert(key, z_m);
                    }
                }
            }
            // Unity's south-west corner is its origin; Unreal's north-west.
            let top = match engine {
                Engine::Unreal => 0,
                Engine::Unity => (world.tiles_y * (t - 1)) as i64,
            };
            for y in 0..h {
                for x in 0..w {
                    let key = (x as i64, top - y as i64);
                    let z = seen
                        .get(&key)
                        .unwrap_or_else(|| panic!("{engine:?}: {key:?}"));
                    assert!(
                        (z - hf.get(x, y) as f64).abs() <= q * 0.51,
                        "{engine:?} ({x}, {y}): {z} for {}",
                        hf.get(x, y)
                    );
                }
            }
            let names: Vec<&str> = world.tiles.iter().map(|p| p.file.as_str()).collect();
            match engine {
                Engine::Unreal => {
                    assert_eq!(names, ["heightmap_x0_y0.png", "heightmap_x1_y0.png"],)
                }
                Engine::Unity => assert_eq!(
                    names,
                    [
                        "heightmap_0_1.raw",
                        "heightmap_1_1.raw",
                        "heightmap_2_1.raw",
                        "heightmap_0_0.raw",
                        "heightmap_1_0.raw",
                        "heightmap_2_0.raw",
                    ],
                ),
            }
        }
    }
}
