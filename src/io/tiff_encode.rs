//! A TIFF encoder for single-band grids: strips are predicted and compressed in
//! parallel (rayon), then written in order with one IFD. Classic TIFF, or
//! BigTIFF when the file could pass 4 GiB. Output is the same whatever the
//! thread count: each strip is compressed independently.

use std::borrow::Cow;
use std::io::Write;

use rayon::prelude::*;

use super::Compression;

/// A tag value.
#[derive(Clone)]
pub enum TagValue {
    Short(Vec<u16>),
    Long(Vec<u32>),
    Double(Vec<f64>),
    Ascii(String),
    /// Offsets or byte counts: LONG in classic TIFF, LONG8 in BigTIFF.
    Offsets(Vec<u64>),
}

/// Sample layout of the grid being written.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Samples {
    F32,
    I16,
}

impl Samples {
    fn bytes(self) -> usize {
        match self {
            Samples::F32 => 4,
            Samples::I16 => 2,
        }
    }
    /// TIFF SampleFormat: 3 IEEE float, 2 signed integer.
    fn format(self) -> u16 {
        match self {
            Samples::F32 => 3,
            Samples::I16 => 2,
        }
    }
}

/// What to write: little-endian sample bytes, row-major.
pub struct Grid<'a> {
    pub width: usize,
    pub height: usize,
    pub samples: Samples,
    pub data: &'a [u8],
}

/// The TIFF predictor used for `samples` under `compression`: horizontal
/// differencing (2) for integers, the floating-point predictor (3) for floats,
/// none for uncompressed data.
pub fn predictor_for(samples: Samples, compression: Compression) -> u16 {
    match (compression, samples) {
        (Compression::None, _) => 1,
        (_, Samples::I16) => 2,
        (_, Samples::F32) => 3,
    }
}

/// Applies the predictor to one row of little-endian samples.
fn predict_row(row: &[u8], samples: Samples, predictor: u16, out: &mut Vec<u8>) {
    match predictor {
        2 => {
            // Horizontal differencing of 16-bit samples, kept little-endian.
            let mut prev = 0u16;
            for c in row.chunks_exact(2) {
                let v = u16::from_le_bytes([c[0], c[1]]);
                out.extend_from_slice(&v.wrapping_sub(prev).to_le_bytes());
                prev = v;
            }
        }
        3 => {
            // Floating-point predictor (Adobe TIFF Technical Note 3): bytes of
            // each sample in big-endian order, grouped by significance, then
            // byte-wise horizontal differencing.
            let n = row.len() / samples.bytes();
            let b = samples.bytes();
            let start = out.len();
            out.resize(start + row.len(), 0);
            let o = &mut out[start..];
            for (i, s) in row.chunks_exact(b).enumerate() {
                for k in 0..b {
                    o[k * n + i] = s[b - 1 - k];
                }
            }
            for j in (1..o.len()).rev() {
                o[j] = o[j].wrapping_sub(o[j - 1]);
            }
        }
        _ => out.extend_from_slice(row),
    }
}

fn compress(raw: Vec<u8>, compression: Compression) -> std::io::Result<Vec<u8>> {
    match compression {
        Compression::None => Ok(raw), // not reached: uncompressed strips are borrowed
        Compression::Deflate => {
            let mut e = flate2::write::ZlibEncoder::new(
                Vec::with_capacity(raw.len() / 2),
                flate2::Compression::new(6),
            );
            e.write_all(&raw)?;
            e.finish()
        }
        Compression::Lzw => weezl::encode::Encoder::with_tiff_size_switch(weezl::BitOrder::Msb, 8)
            .encode(&raw)
            .map_err(std::io::Error::other),
    }
}

const TYPE_ASCII: u16 = 2;
const TYPE_SHORT: u16 = 3;
const TYPE_LONG: u16 = 4;
const TYPE_DOUBLE: u16 = 12;
const TYPE_LONG8: u16 = 16;

/// Encodes `grid` with `extra` tags (GeoTIFF keys, nodata, software) to `w`.
pub fn encode(
    w: &mut impl Write,
    grid: &Grid<'_>,
    compression: Compression,
    extra: Vec<(u16, TagValue)>,
) -> std::io::Result<()> {
    encode_inner(w, grid, compression, extra, false)
}

fn encode_inner(
    w: &mut impl Write,
    grid: &Grid<'_>,
    compression: Compression,
    extra: Vec<(u16, TagValue)>,
    force_big: bool,
) -> std::io::Result<()> {
    let row_bytes = grid.width * grid.samples.bytes();
    let rows_per_strip = ((256 * 1024) / row_bytes.max(1)).clamp(1, grid.height);
    let predictor = predictor_for(grid.samples, compression);
    let strips: Vec<Cow<'_, [u8]>> = if compression == Compression::None {
        // Uncompressed strips are written straight from the caller's bytes.
        grid.data
            .chunks(rows_per_strip * row_bytes)
            .map(Cow::Borrowed)
            .collect()
    } else {
        grid.data
            .par_chunks(rows_per_strip * row_bytes)
            .map(|strip| {
                let mut raw = Vec::with_capacity(strip.len());
                for row in strip.chunks(row_bytes) {
                    predict_row(row, grid.samples, predictor, &mut raw);
                }
                compress(raw, compression).map(Cow::Owned)
            })
            .collect::<std::io::Result<_>>()?
    };

    let data_len: u64 = strips.iter().map(|s| s.len() as u64).sum();
    let big = force_big || data_len + (strips.len() as u64) * 16 + 65536 > u32::MAX as u64;
    let header_len: u64 = if big { 16 } else { 8 };

    // Strips follow the header; the IFD and its out-of-line values follow them.
    let mut offsets = Vec::with_capacity(strips.len());
    let mut pos = header_len;
    for s in &strips {
        offsets.push(pos);
        pos += s.len() as u64;
    }
    let counts: Vec<u64> = strips.iter().map(|s| s.len() as u64).collect();
    let mut tags = image_tags(grid, compression, predictor);
    tags.push((273, TagValue::Offsets(offsets)));
    tags.push((278, TagValue::Long(vec![rows_per_strip as u32])));
    tags.push((279, TagValue::Offsets(counts)));
    tags.extend(extra);
    tags.sort_by_key(|t| t.0);

    // Word-align the IFD.
    let pad = pos % 2;
    let ifd_pos = pos + pad;
    let ifd = ifd_bytes(&tags, ifd_pos, 0, big);

    if big {
        w.write_all(b"II")?;
        w.write_all(&43u16.to_le_bytes())?;
        w.write_all(&8u16.to_le_bytes())?;
        w.write_all(&0u16.to_le_bytes())?;
        w.write_all(&ifd_pos.to_le_bytes())?;
    } else {
        w.write_all(b"II")?;
        w.write_all(&42u16.to_le_bytes())?;
        w.write_all(&(ifd_pos as u32).to_le_bytes())?;
    }
    for s in &strips {
        w.write_all(s)?;
    }
    if pad == 1 {
        w.write_all(&[0])?;
    }
    w.write_all(&ifd)?;
    Ok(())
}

/// The bytes of one IFD holding `tags` (sorted by tag) at `ifd_pos`, its
/// values that do not fit in an entry right after it (each word-aligned),
/// pointing on to the IFD at `next` (0: none).
fn ifd_bytes(tags: &[(u16, TagValue)], ifd_pos: u64, next: u64, big: bool) -> Vec<u8> {
    let (entry_len, count_len, inline_len) = if big {
        (20u64, 8u64, 8usize)
    } else {
        (12, 2, 4)
    };
    let ifd_len = count_len + entry_len * tags.len() as u64 + if big { 8 } else { 4 };
    let mut values_pos = ifd_pos + ifd_len;
    let mut ifd = Vec::with_capacity(ifd_len as usize);
    let mut values = Vec::new();
    if big {
        ifd.extend_from_slice(&(tags.len() as u64).to_le_bytes());
    } else {
        ifd.extend_from_slice(&(tags.len() as u16).to_le_bytes());
    }
    for (tag, v) in tags {
        let (ty, n, bytes) = encode_value(v, big);
        ifd.extend_from_slice(&tag.to_le_bytes());
        ifd.extend_from_slice(&ty.to_le_bytes());
        if big {
            ifd.extend_from_slice(&n.to_le_bytes());
        } else {
            ifd.extend_from_slice(&(n as u32).to_le_bytes());
        }
        if bytes.len() <= inline_len {
            let mut field = bytes;
            field.resize(inline_len, 0);
            ifd.extend_from_slice(&field);
        } else {
            if big {
                ifd.extend_from_slice(&values_pos.to_le_bytes());
            } else {
                ifd.extend_from_slice(&(values_pos as u32).to_le_bytes());
            }
            let mut bytes = bytes;
            if bytes.len() % 2 == 1 {
                bytes.push(0);
            }
            values_pos += bytes.len() as u64;
            values.extend_from_slice(&bytes);
        }
    }
    if big {
        ifd.extend_from_slice(&next.to_le_bytes());
    } else {
        ifd.extend_from_slice(&(next as u32).to_le_bytes());
    }
    ifd.extend_from_slice(&values);
    ifd
}

/// A tag value's TIFF type, count and little-endian bytes.
fn encode_value(v: &TagValue, big: bool) -> (u16, u64, Vec<u8>) {
    let mut b = Vec::new();
    let (ty, n) = match v {
        TagValue::Short(x) => {
            x.iter().for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
            (TYPE_SHORT, x.len())
        }
        TagValue::Long(x) => {
            x.iter().for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
            (TYPE_LONG, x.len())
        }
        TagValue::Double(x) => {
            x.iter().for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
            (TYPE_DOUBLE, x.len())
        }
        TagValue::Ascii(s) => {
            b.extend_from_slice(s.as_bytes());
            b.push(0);
            (TYPE_ASCII, b.len())
        }
        TagValue::Offsets(x) if big => {
            x.iter().for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
            (TYPE_LONG8, x.len())
        }
        TagValue::Offsets(x) => {
            x.iter()
                .for_each(|v| b.extend_from_slice(&(*v as u32).to_le_bytes()));
            (TYPE_LONG, x.len())
        }
    };
    (ty, n as u64, b)
}

/// The tags every image of a file has, beside its chunks' offsets and sizes.
fn image_tags(grid: &Grid<'_>, compression: Compression, predictor: u16) -> Vec<(u16, TagValue)> {
    vec![
        (256, TagValue::Long(vec![grid.width as u32])),
        (257, TagValue::Long(vec![grid.height as u32])),
        (
            258,
            TagValue::Short(vec![(grid.samples.bytes() * 8) as u16]),
        ),
        (
            259,
            TagValue::Short(vec![match compression {
                Compression::None => 1,
                Compression::Lzw => 5,
                Compression::Deflate => 8,
            }]),
        ),
        (262, TagValue::Short(vec![1])),
        (277, TagValue::Short(vec![1])),
        (284, TagValue::Short(vec![1])),
        (317, TagValue::Short(vec![predictor])),
        (339, TagValue::Short(vec![grid.samples.format()])),
    ]
}

/// The side of a Cloud-Optimized GeoTIFF's tiles, as GDAL's COG driver
/// writes them by default.
pub const COG_TILE: usize = 512;

/// GDAL's structural metadata for a COG: IFDs before the data, tiles in
/// row-major order, each with its size before it and its last 4 bytes
/// repeated after it (what `gdalinfo` reports as `LAYOUT=COG`, and lets a
/// reader over HTTP fetch a tile with one range request).
const COG_GHOST: &str = "LAYOUT=IFDS_BEFORE_DATA\nBLOCK_ORDER=ROW_MAJOR\nBLOCK_LEADER=SIZE_AS_UINT4\nBLOCK_TRAILER=LAST_4_BYTES_REPEATED\nKNOWN_INCOMPATIBLE_EDITION=NO\n ";

/// Encodes a Cloud-Optimized GeoTIFF as GDAL's COG driver lays one out:
/// the header, GDAL's structural metadata, the IFDs of `levels` (the full
/// image first, with `extra` tags; then its overviews, each smaller,
/// tagged as reduced-resolution images with `overview_extra`), then the
/// tiles of the smallest overview first and of the full image last, each
/// `COG_TILE`² (edge tiles padded with zeros), predicted and compressed in
/// parallel. BigTIFF when the file could pass 4 GiB.
pub fn encode_cog(
    w: &mut impl Write,
    levels: &[Grid<'_>],
    compression: Compression,
    extra: Vec<(u16, TagValue)>,
    overview_extra: Vec<(u16, TagValue)>,
) -> std::io::Result<()> {
    let t = COG_TILE;
    let Some(first) = levels.first() else {
        return Err(std::io::Error::other("a COG needs an image"));
    };
    let samples = first.samples;
    let sb = samples.bytes();
    let predictor = predictor_for(samples, compression);
    // Every tile of every level, in the order of the levels.
    let jobs: Vec<(usize, usize, usize)> = levels
        .iter()
        .enumerate()
        .flat_map(|(l, g)| {
            let (across, down) = (g.width.div_ceil(t), g.height.div_ceil(t));
            (0..down).flat_map(move |ty| (0..across).map(move |tx| (l, tx, ty)))
        })
        .collect();
    let tiles: Vec<Vec<u8>> = jobs
        .par_iter()
        .map(|&(l, tx, ty)| {
            let g = &levels[l];
            let row_bytes = g.width * sb;
            let mut raw = Vec::with_capacity(t * t * sb);
            let mut line = vec![0u8; t * sb];
            for y in 0..t {
                line.iter_mut().for_each(|b| *b = 0);
                let sy = ty * t + y;
                if sy < g.height {
                    let x0 = tx * t;
                    let n = t.min(g.width - x0);
                    let at = sy * row_bytes + x0 * sb;
                    line[..n * sb].copy_from_slice(&g.data[at..at + n * sb]);
                }
                predict_row(&line, samples, predictor, &mut raw);
            }
            if compression == Compression::None {
                Ok(raw)
            } else {
                compress(raw, compression)
            }
        })
        .collect::<std::io::Result<_>>()?;
    let mut by_level: Vec<Vec<&Vec<u8>>> = vec![Vec::new(); levels.len()];
    for (&(l, _, _), tile) in jobs.iter().zip(&tiles) {
        by_level[l].push(tile);
    }
    // Leader and trailer: 4 bytes each around every tile.
    let data_len: u64 = tiles.iter().map(|t| t.len() as u64 + 8).sum();
    let big = data_len + (tiles.len() as u64) * 16 + 65536 > u32::MAX as u64;
    let header_len: u64 = if big { 16 } else { 8 };
    let ghost = format!(
        "GDAL_STRUCTURAL_METADATA_SIZE={:06} bytes\n{COG_GHOST}",
        COG_GHOST.len()
    );
    // Each level's tags, with placeholder offsets to size its IFD.
    let tags_of = |l: usize, offsets: Vec<u64>| {
        let g = &levels[l];
        let mut tags = image_tags(g, compression, predictor);
        tags.push((322, TagValue::Short(vec![t as u16])));
        tags.push((323, TagValue::Short(vec![t as u16])));
        tags.push((
            325,
            TagValue::Offsets(by_level[l].iter().map(|b| b.len() as u64).collect()),
        ));
        tags.push((324, TagValue::Offsets(offsets)));
        if l == 0 {
            tags.extend(extra.iter().cloned());
        } else {
            // NewSubfileType: a reduced-resolution version of the image.
            tags.push((254, TagValue::Long(vec![1])));
            tags.extend(overview_extra.iter().cloned());
        }
        tags.sort_by_key(|t| t.0);
        tags
    };
    let mut ifd_pos = Vec::with_capacity(levels.len());
    let mut pos = header_len + ghost.len() as u64;
    for (l, tiles) in by_level.iter().enumerate() {
        pos += pos % 2;
        ifd_pos.push(pos);
        pos += ifd_bytes(&tags_of(l, vec![0; tiles.len()]), pos, 0, big).len() as u64;
    }
    // Tiles: the smallest overview first, the full image last.
    let mut offsets: Vec<Vec<u64>> = vec![Vec::new(); levels.len()];
    for l in (0..levels.len()).rev() {
        for tile in &by_level[l] {
            offsets[l].push(pos + 4);
            pos += tile.len() as u64 + 8;
        }
    }
    if big {
        w.write_all(b"II")?;
        w.write_all(&43u16.to_le_bytes())?;
        w.write_all(&8u16.to_le_bytes())?;
        w.write_all(&0u16.to_le_bytes())?;
        w.write_all(&ifd_pos[0].to_le_bytes())?;
    } else {
        w.write_all(b"II")?;
        w.write_all(&42u16.to_le_bytes())?;
        w.write_all(&(ifd_pos[0] as u32).to_le_bytes())?;
    }
    w.write_all(ghost.as_bytes())?;
    let mut written = header_len + ghost.len() as u64;
    for l in 0..levels.len() {
        if written < ifd_pos[l] {
            w.write_all(&[0])?;
            written += 1;
        }
        let next = ifd_pos.get(l + 1).copied().unwrap_or(0);
        let ifd = ifd_bytes(&tags_of(l, offsets[l].clone()), ifd_pos[l], next, big);
        w.write_all(&ifd)?;
        written += ifd.len() as u64;
    }
    for l in (0..levels.len()).rev() {
        for tile in &by_level[l] {
            w.write_all(&(tile.len() as u32).to_le_bytes())?;
            w.write_all(tile)?;
            let mut trailer = [0u8; 4];
            let n = tile.len().min(4);
            trailer[4 - n..].copy_from_slice(&tile[tile.len() - n..]);
            w.write_all(&trailer)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bigtiff_layout_reads_back() {
        let (w, h) = (300usize, 700usize);
        let vals: Vec<f32> = (0..w * h)
            .map(|i| (i as f32 * 0.37).sin() * 1000.0)
            .collect();
        let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        for (c, big) in [
            (Compression::Deflate, true),
            (Compression::None, true),
            (Compression::Lzw, false),
        ] {
            let grid = Grid {
                width: w,
                height: h,
                samples: Samples::F32,
                data: &bytes,
            };
            let mut out = Vec::new();
            encode_inner(
                &mut out,
                &grid,
                c,
                vec![(305, TagValue::Ascii("t".into()))],
                big,
            )
            .unwrap();
            assert_eq!(out[2], if big { 43 } else { 42 });
            let hf = crate::io::geotiff::read_bytes(&out, std::path::Path::new("t.tif")).unwrap();
            assert_eq!(hf.data(), &vals[..]);
        }
    }
}
