//! A TIFF encoder for single-band grids: strips are predicted and compressed in
//! parallel (rayon), then written in order with one IFD. Classic TIFF, or
//! BigTIFF when the file could pass 4 GiB. Output is the same whatever the
//! thread count: each strip is compressed independently.

use std::borrow::Cow;
use std::io::Write;

use rayon::prelude::*;

use super::Compression;

/// A tag value.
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
    let mut tags: Vec<(u16, TagValue)> = vec![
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
        (273, TagValue::Offsets(offsets)),
        (277, TagValue::Short(vec![1])),
        (278, TagValue::Long(vec![rows_per_strip as u32])),
        (279, TagValue::Offsets(counts)),
        (284, TagValue::Short(vec![1])),
        (317, TagValue::Short(vec![predictor])),
        (339, TagValue::Short(vec![grid.samples.format()])),
    ];
    tags.extend(extra);
    tags.sort_by_key(|t| t.0);

    // Word-align the IFD.
    let pad = pos % 2;
    let ifd_pos = pos + pad;
    let (entry_len, count_len, inline_len) = if big {
        (20u64, 8u64, 8usize)
    } else {
        (12, 2, 4)
    };
    let ifd_len = count_len + entry_len * tags.len() as u64 + if big { 8 } else { 4 };
    let mut values_pos = ifd_pos + ifd_len;

    let encode_value = |v: &TagValue| -> (u16, u64, Vec<u8>) {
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
    };

    let mut ifd = Vec::with_capacity(ifd_len as usize);
    let mut values = Vec::new();
    if big {
        ifd.extend_from_slice(&(tags.len() as u64).to_le_bytes());
    } else {
        ifd.extend_from_slice(&(tags.len() as u16).to_le_bytes());
    }
    for (tag, v) in &tags {
        let (ty, n, bytes) = encode_value(v);
        ifd.extend_from_slice(&tag.to_le_bytes());
        ifd.extend_from_slice(&ty.to_le_bytes());
        if big {
            ifd.extend_from_slice(&n.to_le_bytes());
        } else {
            ifd.extend_from_slice(&(n as u32).to_le_bytes());
        }
        if bytes.len() <= inline_len {
            let mut field = bytes.clone();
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
    // No further IFD.
    ifd.extend_from_slice(&if big { vec![0u8; 8] } else { vec![0u8; 4] });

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
    w.write_all(&values)?;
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
