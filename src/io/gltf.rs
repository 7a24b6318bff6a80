//! glTF 2.0 binary (`.glb`) output: the heightfield as one triangle mesh
//! that Blender, Godot, Unity and three.js open.
//!
//! Units are metres, Y up, X east and Z south (glTF is right-handed, so
//! north is −Z): vertex `(col, row)` lies at `(col · dx, h, row · dz)` less
//! the grid's horizontal centre, with `dx`, `dz` the cell size (for a
//! geographic grid of unequal cells, the ground size east–west and
//! north–south), so the mesh is centred on the origin at its true size and
//! elevation. Each vertex has a normal (from central differences of the
//! heights) and a texture coordinate (0..1 across the grid, v down, so a
//! north-up image of the same grid drapes over it). Each grid square is two
//! triangles, counter-clockwise seen from above. The heightfield's
//! georeferencing, when it has one, goes into the scene's `extras`
//! (`crs_epsg`, `transform`, and the grid's `width` and `height` in cells)
//! so that tools can place the mesh.
//!
//! With `max_vertices`, the grid is decimated by keeping every k-th column
//! and row (always the last ones too, so the extent stays exact) for the
//! smallest k that fits.
//!
//! The writer is ours: the document is one fixed mesh of four accessors,
//! which `serde_json` writes in a few lines, while a glTF object-model crate
//! would take as much code to fill in; CI checks the files with the Khronos
//! glTF-Validator.

use std::io::Write;
use std::path::Path;

use serde_json::json;

use super::{require_no_voids, write_atomic};
use crate::error::{Error, Result};
use crate::heightfield::Heightfield;

/// The fewest vertices a decimated mesh may have (2 × 2).
pub const MIN_VERTICES: usize = 4;

/// The columns (or rows) kept of `n` at stride `k`: 0, k, 2k, …, and n − 1.
fn kept(n: usize, k: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (0..n).step_by(k).collect();
    if v.last() != Some(&(n - 1)) {
        v.push(n - 1);
    }
    v
}

/// The kept columns and rows: every one, or with `max_vertices` every k-th
/// for the smallest k whose grid fits.
fn grid(w: usize, h: usize, max_vertices: Option<usize>) -> (Vec<usize>, Vec<usize>) {
    let mut k = 1;
    loop {
        let (cols, rows) = (kept(w, k), kept(h, k));
        match max_vertices {
            Some(max) if cols.len() * rows.len() > max && (cols.len() > 2 || rows.len() > 2) => {
                k += 1;
            }
            _ => return (cols, rows),
        }
    }
}

/// The GLB bytes of `hf` (see the module documentation). `path` names the
/// file in errors.
pub fn encode(hf: &Heightfield, path: &Path, max_vertices: Option<usize>) -> Result<Vec<u8>> {
    require_no_voids(hf, path, "a glTF mesh")?;
    if let Some(m) = max_vertices
        && m < MIN_VERTICES
    {
        return Err(Error::encode(
            path,
            format!("max_vertices must be at least {MIN_VERTICES}, not {m}"),
        ));
    }
    let (w, h) = (hf.width(), hf.height());
    if w < 2 || h < 2 {
        return Err(Error::encode(
            path,
            format!("a mesh needs at least 2 × 2 cells, not {w} × {h}"),
        ));
    }
    let (cols, rows) = grid(w, h, max_vertices);
    let (nx, nz) = (cols.len(), rows.len());
    let n = nx * nz;
    if n > u32::MAX as usize {
        return Err(Error::encode(
            path,
            format!("{n} vertices do not fit glTF's 32-bit indices; give max_vertices"),
        ));
    }
    // Square cells are the declared cell size; a geographic grid of
    // unequal cells keeps its ground size along each axis.
    let (dx, dz) = if hf.has_square_cells() {
        (hf.cell_size(), hf.cell_size())
    } else {
        hf.ground_cell_size()
    };
    let (cx, cz) = ((w - 1) as f64 * dx / 2.0, (h - 1) as f64 * dz / 2.0);
    let at = |c: usize, r: usize| hf.get(c, r) as f64;
    let mut positions = Vec::with_capacity(n * 3);
    let mut normals = Vec::with_capacity(n * 3);
    let mut uvs = Vec::with_capacity(n * 2);
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for (j, &r) in rows.iter().enumerate() {
        for (i, &c) in cols.iter().enumerate() {
            let p = [
                (c as f64 * dx - cx) as f32,
                at(c, r) as f32,
                (r as f64 * dz - cz) as f32,
            ];
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
            positions.extend_from_slice(&p);
            // Central differences between the neighbouring kept vertices
            // (one-sided at the edges), in metres per metre.
            let (cl, cr) = (cols[i.saturating_sub(1)], cols[(i + 1).min(nx - 1)]);
            let (ru, rd) = (rows[j.saturating_sub(1)], rows[(j + 1).min(nz - 1)]);
            let gx = (at(cr, r) - at(cl, r)) / ((cr - cl) as f64 * dx);
            let gz = (at(c, rd) - at(c, ru)) / ((rd - ru) as f64 * dz);
            let len = (gx * gx + 1.0 + gz * gz).sqrt();
            normals.extend_from_slice(&[
                (-gx / len) as f32,
                (1.0 / len) as f32,
                (-gz / len) as f32,
            ]);
            uvs.extend_from_slice(&[
                (c as f64 / (w - 1) as f64) as f32,
                (r as f64 / (h - 1) as f64) as f32,
            ]);
        }
    }
    let mut indices: Vec<u32> = Vec::with_capacity((nx - 1) * (nz - 1) * 6);
    for j in 0..nz - 1 {
        for i in 0..nx - 1 {
            let a = (j * nx + i) as u32;
            let (b, c, d) = (a + 1, a + nx as u32, a + nx as u32 + 1);
            // a b / c d, north up: a → c → b and b → c → d turn
            // counter-clockwise seen from +Y.
            indices.extend_from_slice(&[a, c, b, b, c, d]);
        }
    }

    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut view = |bin: &mut Vec<u8>, bytes: &[u8], target: u32| {
        let offset = bin.len();
        bin.extend_from_slice(bytes);
        views.push(json!({
            "buffer": 0, "byteOffset": offset, "byteLength": bytes.len(), "target": target,
        }));
        views.len() - 1
    };
    const ARRAY_BUFFER: u32 = 34962;
    const ELEMENT_ARRAY_BUFFER: u32 = 34963;
    const FLOAT: u32 = 5126;
    const UNSIGNED_INT: u32 = 5125;
    // glTF's binary data is little-endian whatever the machine's order.
    let f32s = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
    let vp = view(&mut bin, &f32s(&positions), ARRAY_BUFFER);
    let vn = view(&mut bin, &f32s(&normals), ARRAY_BUFFER);
    let vt = view(&mut bin, &f32s(&uvs), ARRAY_BUFFER);
    let u32s: Vec<u8> = indices.iter().flat_map(|x| x.to_le_bytes()).collect();
    let vi = view(&mut bin, &u32s, ELEMENT_ARRAY_BUFFER);
    let mut scene = json!({ "nodes": [0] });
    if let Some(g) = hf.georef() {
        scene["extras"] = json!({
            "crs_epsg": g.crs.and_then(|c| c.epsg),
            "transform": g.transform,
            "width": w,
            "height": h,
        });
    }
    let doc = json!({
        "asset": { "version": "2.0", "generator": concat!("styledem ", env!("CARGO_PKG_VERSION")) },
        "scene": 0,
        "scenes": [scene],
        "nodes": [{ "mesh": 0, "name": "terrain" }],
        "meshes": [{
            "name": "terrain",
            "primitives": [{
                "attributes": { "POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2 },
                "indices": 3,
                "mode": 4,
            }],
        }],
        "accessors": [
            { "bufferView": vp, "componentType": FLOAT, "count": n, "type": "VEC3",
              "min": lo, "max": hi },
            { "bufferView": vn, "componentType": FLOAT, "count": n, "type": "VEC3" },
            { "bufferView": vt, "componentType": FLOAT, "count": n, "type": "VEC2" },
            { "bufferView": vi, "componentType": UNSIGNED_INT, "count": indices.len(),
              "type": "SCALAR" },
        ],
        "bufferViews": views,
        "buffers": [{ "byteLength": bin.len() }],
    });
    let mut text = serde_json::to_vec(&doc).map_err(|e| Error::encode(path, e.to_string()))?;
    // Chunks are 4-byte aligned: JSON padded with spaces, binary with zeros.
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + text.len() + 8 + bin.len();
    let total = u32::try_from(total).map_err(|_| {
        Error::encode(
            path,
            format!("a {total}-byte mesh exceeds GLB's 4 GiB; give max_vertices"),
        )
    })?;
    let mut out = Vec::with_capacity(total as usize);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total.to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    Ok(out)
}

/// Writes `hf` as a GLB file, atomically.
pub fn write(hf: &Heightfield, path: &Path, max_vertices: Option<usize>) -> Result<()> {
    let bytes = encode(hf, path, max_vertices)?;
    write_atomic(path, |w| {
        w.write_all(&bytes).map_err(|e| Error::io(path, e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The JSON chunk and the binary chunk of a GLB file.
    fn chunks(b: &[u8]) -> (serde_json::Value, &[u8]) {
        assert_eq!(&b[0..4], b"glTF");
        assert_eq!(u32::from_le_bytes(b[4..8].try_into().unwrap()), 2);
        assert_eq!(
            u32::from_le_bytes(b[8..12].try_into().unwrap()) as usize,
            b.len()
        );
        let jl = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
        assert_eq!(&b[16..20], b"JSON");
        let doc = serde_json::from_slice(&b[20..20 + jl]).unwrap();
        let bl = u32::from_le_bytes(b[20 + jl..24 + jl].try_into().unwrap()) as usize;
        assert_eq!(&b[24 + jl..28 + jl], b"BIN\0");
        (doc, &b[28 + jl..28 + jl + bl])
    }

    fn floats(doc: &serde_json::Value, bin: &[u8], accessor: usize) -> Vec<f32> {
        let view = &doc["bufferViews"]
            [doc["accessors"][accessor]["bufferView"].as_u64().unwrap() as usize];
        let (o, l) = (
            view["byteOffset"].as_u64().unwrap() as usize,
            view["byteLength"].as_u64().unwrap() as usize,
        );
        bin[o..o + l]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    }

    #[test]
    fn a_tilted_plane_has_its_extent_heights_and_upward_normals() {
        // 5 × 3 cells of 10 m, rising 1 m per metre eastwards.
        let data: Vec<f32> = (0..15).map(|i| (i % 5) as f32 * 10.0 + 100.0).collect();
        let hf = Heightfield::new(5, 3, data, 10.0).unwrap();
        let b = encode(&hf, Path::new("t.glb"), None).unwrap();
        let (doc, bin) = chunks(&b);
        let pos = &doc["accessors"][0];
        assert_eq!(pos["count"], 15);
        assert_eq!(pos["min"], json!([-20.0, 100.0, -10.0]));
        assert_eq!(pos["max"], json!([20.0, 140.0, 10.0]));
        assert_eq!(doc["accessors"][3]["count"], 4 * 2 * 6);
        let p = floats(&doc, bin, 0);
        // Vertex (col 4, row 2): the south-east corner.
        assert_eq!(&p[14 * 3..15 * 3], &[20.0, 140.0, 10.0]);
        // The normal of a slope of 1 eastwards leans west at 45°.
        let nrm = floats(&doc, bin, 1);
        for v in nrm.chunks(3) {
            let s = std::f32::consts::FRAC_1_SQRT_2;
            assert!((v[0] + s).abs() < 1e-6 && (v[1] - s).abs() < 1e-6 && v[2].abs() < 1e-6);
        }
        // Every triangle faces up: its winding is counter-clockwise seen
        // from +Y, so (b − a) × (c − a) points up.
        let idx: Vec<u32> = {
            let view = &doc["bufferViews"][3];
            let o = view["byteOffset"].as_u64().unwrap() as usize;
            let l = view["byteLength"].as_u64().unwrap() as usize;
            bin[o..o + l]
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        for t in idx.chunks(3) {
            let v = |k: u32| &p[k as usize * 3..k as usize * 3 + 3];
            let (a, b, c) = (v(t[0]), v(t[1]), v(t[2]));
            let (u, w) = ([b[0] - a[0], b[2] - a[2]], [c[0] - a[0], c[2] - a[2]]);
            // The cross product's Y component: u_z · w_x − u_x · w_z.
            assert!(u[1] * w[0] - u[0] * w[1] > 0.0, "{t:?}");
        }
        let uv = floats(&doc, bin, 2);
        assert_eq!(&uv[14 * 2..], &[1.0, 1.0]);
    }

    #[test]
    fn decimation_keeps_the_extent_within_the_vertex_budget() {
        let hf = Heightfield::new(101, 51, vec![0.0; 101 * 51], 30.0).unwrap();
        let b = encode(&hf, Path::new("t.glb"), Some(400)).unwrap();
        let (doc, _) = chunks(&b);
        let n = doc["accessors"][0]["count"].as_u64().unwrap();
        assert!((100..=400).contains(&n), "{n}");
        assert_eq!(doc["accessors"][0]["min"][0], json!(-1500.0));
        assert_eq!(doc["accessors"][0]["max"][2], json!(750.0));
    }

    #[test]
    fn voids_and_tiny_budgets_are_refused_with_the_path() {
        let hf = Heightfield::new(3, 3, vec![0.0; 9], 1.0)
            .unwrap()
            .with_voids(vec![
                false, true, false, false, false, false, false, false, false,
            ])
            .unwrap();
        let e = encode(&hf, Path::new("v.glb"), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("v.glb") && e.contains("void"), "{e}");
        let hf = Heightfield::new(3, 3, vec![0.0; 9], 1.0).unwrap();
        let e = encode(&hf, Path::new("v.glb"), Some(3))
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_vertices"), "{e}");
    }
}
