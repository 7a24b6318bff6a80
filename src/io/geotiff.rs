//! GeoTIFF heightfields.
//!
//! Read: one band of int8/16/32, uint8/16/32, float32 or float64; stripped or
//! tiled; uncompressed, LZW, deflate or PackBits; predictors 1, 2 and 3;
//! ModelPixelScale + ModelTiepoint or ModelTransformation; geographic and
//! projected EPSG codes; PixelIsArea and PixelIsPoint (shifted to corners as GDAL
//! does); the `GDAL_NODATA` tag. Write: float32 (default) or int16, deflate
//! (default) or LZW with the horizontal (int16) or floating-point (float32)
//! predictor, or uncompressed; strips compressed in parallel
//! ([`super::tiff_encode`]); the same tags.

use std::io::{Cursor, Seek, Write};
use std::path::Path;

use rayon::prelude::*;
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::tags::Tag;

use super::tiff_encode::{self, Grid, Samples, TagValue};
use super::{SampleType, WriteOptions};
use crate::error::{Error, Result};
use crate::heightfield::{
    Crs, GeoKeyDirectory, GeoRef, Heightfield, check_size, metres_per_degree,
};

const KEY_MODEL_TYPE: u16 = 1024;
const KEY_RASTER_TYPE: u16 = 1025;
const KEY_GEOGRAPHIC_TYPE: u16 = 2048;
const KEY_GEOG_ANGULAR_UNITS: u16 = 2054;
const KEY_PROJECTED_TYPE: u16 = 3072;
const KEY_PROJ_LINEAR_UNITS: u16 = 3076;
const MODEL_PROJECTED: u16 = 1;
const MODEL_GEOGRAPHIC: u16 = 2;
const RASTER_PIXEL_IS_AREA: u16 = 1;
const RASTER_PIXEL_IS_POINT: u16 = 2;
const USER_DEFINED: u16 = 32767;

/// The largest expansion of the supported compressions (LZW: about 1365:1).
const MAX_EXPANSION: u64 = 1400;

/// Nodata value written for voids.
pub const NODATA_OUT: f64 = -32768.0;

fn compression_name(code: u16) -> String {
    match code {
        2 => "CCITT Huffman".into(),
        3 => "CCITT fax 3".into(),
        4 => "CCITT fax 4".into(),
        6 => "old-style JPEG".into(),
        7 => "JPEG".into(),
        34712 => "JPEG 2000".into(),
        34887 => "LERC".into(),
        34925 => "LZMA".into(),
        50000 => "ZSTD".into(),
        50001 => "WebP".into(),
        c => format!("method {c}"),
    }
}

fn check_compression(code: u16, path: &Path) -> Result<()> {
    if matches!(code, 1 | 5 | 8 | 32946 | 32773) {
        Ok(())
    } else {
        Err(Error::unsupported(
            path,
            format!("compression {}", compression_name(code)),
        ))
    }
}

fn map_tiff_err(path: &Path, e: tiff::TiffError) -> Error {
    use tiff::TiffError as T;
    match e {
        T::UnsupportedError(u) => Error::unsupported(path, format!("TIFF feature ({u})")),
        T::LimitsExceeded => Error::limits(path, "TIFF data exceeds the size limit"),
        T::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            Error::decode(path, "truncated TIFF: the file ends before its data does")
        }
        T::IoError(io) => Error::decode(path, format!("invalid TIFF: {io}")),
        T::FormatError(f) => Error::decode(path, format!("invalid TIFF: {f}")),
        other => Error::decode(path, format!("invalid TIFF: {other}")),
    }
}

/// The values of one GeoKey directory.
#[derive(Default)]
struct GeoKeys {
    model_type: Option<u16>,
    raster_type: Option<u16>,
    geographic_type: Option<u16>,
    projected_type: Option<u16>,
    linear_units: Option<u16>,
}

fn parse_geokeys(dir: &[u16]) -> GeoKeys {
    let mut keys = GeoKeys::default();
    if dir.len() < 4 {
        return keys;
    }
    let n = dir[3] as usize;
    for k in 0..n {
        let Some(e) = dir.get(4 + 4 * k..8 + 4 * k) else {
            break;
        };
        // Only SHORT values stored inline (location 0) are needed here.
        if e[1] != 0 {
            continue;
        }
        let v = Some(e[3]);
        match e[0] {
            KEY_MODEL_TYPE => keys.model_type = v,
            KEY_RASTER_TYPE => keys.raster_type = v,
            KEY_GEOGRAPHIC_TYPE => keys.geographic_type = v,
            KEY_PROJECTED_TYPE => keys.projected_type = v,
            KEY_PROJ_LINEAR_UNITS => keys.linear_units = v,
            _ => {}
        }
    }
    keys
}

fn tag_f64s<R: std::io::Read + Seek>(d: &mut Decoder<R>, tag: Tag) -> Option<Vec<f64>> {
    d.find_tag(tag).ok().flatten()?.into_f64_vec().ok()
}

/// Inline SHORT/LONG/LONG8 values of `tags` in the first IFD, read straight
/// from the bytes, so that size and compression are checked before the TIFF
/// decoder (which validates and allocates) sees the file.
/// An entry whose count is more than the file could hold is an error.
fn peek_first_ifd(bytes: &[u8], tags: &[u16]) -> std::result::Result<Vec<Option<u64>>, String> {
    let mut out = vec![None; tags.len()];
    let le = match bytes.get(..2) {
        Some(b"II") => true,
        Some(b"MM") => false,
        _ => return Ok(out),
    };
    let rd = |off: usize, n: usize| -> Option<u64> {
        let b = bytes.get(off..off.checked_add(n)?)?;
        let mut v = 0u64;
        for i in 0..n {
            let byte = if le { b[n - 1 - i] } else { b[i] };
            v = (v << 8) | byte as u64;
        }
        Some(v)
    };
    let Some(magic) = rd(2, 2) else {
        return Ok(out);
    };
    let big = magic == 43;
    let (ifd, count_size, entry_size, value_off) = if big {
        (rd(8, 8), 8, 20, 12)
    } else {
        (rd(4, 4), 2, 12, 8)
    };
    let Some(ifd) = ifd.and_then(|v| usize::try_from(v).ok()) else {
        return Ok(out);
    };
    let Some(n) = rd(ifd, count_size) else {
        return Ok(out);
    };
    for k in 0..n.min(4096) as usize {
        let e = ifd + count_size + k * entry_size;
        let (Some(tag), Some(ty)) = (rd(e, 2), rd(e + 2, 2)) else {
            break;
        };
        // A tag cannot hold more values than the file has bytes: the TIFF
        // decoder would allocate for the count before reading (a 4 GB
        // allocation for a GeoTIFF tag claiming 2^27 doubles, found by
        // fuzzing).
        if let (Some(count), Some(size)) = (rd(e + 4, count_size.max(4)), type_size(ty))
            && count.saturating_mul(size) > bytes.len() as u64
        {
            return Err(format!(
                "tag {tag} claims {count} values but the file has only {} bytes",
                bytes.len()
            ));
        }
        let width = match ty {
            3 => 2,
            4 => 4,
            16 => 8,
            _ => continue,
        };
        if let Some(i) = tags.iter().position(|&t| t as u64 == tag) {
            out[i] = rd(e + value_off, width);
        }
    }
    Ok(out)
}

/// Bytes per value of a TIFF field type.
fn type_size(ty: u64) -> Option<u64> {
    match ty {
        1 | 2 | 6 | 7 => Some(1),
        3 | 8 => Some(2),
        4 | 9 | 11 | 13 => Some(4),
        5 | 10 | 12 | 16 | 17 | 18 => Some(8),
        _ => None,
    }
}

/// Decoder limits: a whole image up to `MAX_CELLS` float64 samples.
fn decoder_limits() -> Limits {
    let mut limits = Limits::default();
    limits.decoding_buffer_size = (crate::heightfield::MAX_CELLS as usize) * 8;
    limits.intermediate_buffer_size = 1 << 30;
    limits.ifd_value_size = 64 << 20;
    limits
}

/// Reads the bytes of a GeoTIFF named `path`.
pub fn read_bytes(bytes: &[u8], path: &Path) -> Result<Heightfield> {
    let err = |e| map_tiff_err(path, e);
    let peeked =
        peek_first_ifd(bytes, &[256, 257, 258, 259]).map_err(|r| Error::decode(path, r))?;
    if let [Some(w), Some(h), bits, compression] = peeked[..] {
        let cells = check_size(w, h).map_err(|r| Error::limits(path, r))?;
        check_compression(compression.unwrap_or(1) as u16, path)?;
        // No supported compression expands data more than about 1400:1 (LZW's
        // worst case), so a header claiming more is corrupt: refuse it before
        // the decoder allocates the image.
        let claimed = cells as u64 * (bits.unwrap_or(8).clamp(1, 64).div_ceil(8));
        if claimed > (bytes.len() as u64).saturating_mul(MAX_EXPANSION) {
            return Err(Error::decode(
                path,
                format!(
                    "the header claims {w}×{h} samples ({claimed} bytes) but the file has only {} bytes",
                    bytes.len()
                ),
            ));
        }
    }
    let mut d = Decoder::new(Cursor::new(bytes))
        .map_err(err)?
        .with_limits(decoder_limits());
    let (w, h) = d.dimensions().map_err(err)?;
    check_size(w as u64, h as u64).map_err(|r| Error::limits(path, r))?;
    let compression = d
        .find_tag_unsigned::<u16>(Tag::Compression)
        .map_err(err)?
        .unwrap_or(1);
    check_compression(compression, path)?;
    let spp = d
        .find_tag_unsigned::<u16>(Tag::SamplesPerPixel)
        .map_err(err)?
        .unwrap_or(1);
    if spp != 1 {
        return Err(Error::unsupported(
            path,
            format!("a TIFF with {spp} samples per pixel (a heightfield has one band)"),
        ));
    }
    let nodata: Option<f64> = d
        .find_tag(Tag::GdalNodata)
        .ok()
        .flatten()
        .and_then(|v| v.into_string().ok())
        .and_then(|s| {
            let s = s.trim_matches(char::from(0)).trim();
            if s.eq_ignore_ascii_case("nan") {
                Some(f64::NAN)
            } else {
                s.parse().ok()
            }
        });
    let directory = d
        .find_tag(Tag::GeoKeyDirectoryTag)
        .ok()
        .flatten()
        .and_then(|v| v.into_u16_vec().ok());
    let keys = directory.as_deref().map(parse_geokeys).unwrap_or_default();
    let scale = tag_f64s(&mut d, Tag::ModelPixelScaleTag);
    let tiepoint = tag_f64s(&mut d, Tag::ModelTiepointTag);
    let matrix = tag_f64s(&mut d, Tag::ModelTransformationTag);

    let (w, h) = (w as usize, h as usize);
    let data = decode_parallel(&mut d, bytes, w, h, compression, path)?;
    let nodata32 = nodata.map(|n| n as f32);
    let is_void = |v: f32| v.is_nan() || nodata32.is_some_and(|n| v == n);
    let voids = if data.par_iter().any(|&v| is_void(v)) {
        data.par_iter().map(|&v| is_void(v)).collect()
    } else {
        Vec::new()
    };

    // Georeferencing.
    let transform = match (&matrix, &scale, &tiepoint) {
        (Some(m), _, _) if m.len() >= 16 => Some([m[3], m[0], m[1], m[7], m[4], m[5]]),
        (_, Some(s), Some(t)) if s.len() >= 2 && t.len() >= 6 => Some([
            t[3] - t[0] * s[0],
            s[0],
            0.0,
            t[4] + t[1] * s[1],
            0.0,
            -s[1],
        ]),
        _ => None,
    };
    let pixel_is_point = keys.raster_type == Some(RASTER_PIXEL_IS_POINT);
    let crs = match keys.model_type {
        Some(MODEL_GEOGRAPHIC) => Some(Crs {
            epsg: keys
                .geographic_type
                .filter(|&c| c != USER_DEFINED)
                .map(u32::from),
            geographic: true,
        }),
        Some(MODEL_PROJECTED) => Some(Crs {
            epsg: keys
                .projected_type
                .filter(|&c| c != USER_DEFINED)
                .map(u32::from),
            geographic: false,
        }),
        _ => None,
    };
    // A user-defined CRS is kept as the file defines it, to be written back.
    let geokeys = match (crs, directory) {
        (Some(c), Some(directory)) if c.epsg.is_none() => Some(GeoKeyDirectory {
            directory,
            doubles: tag_f64s(&mut d, Tag::GeoDoubleParamsTag).unwrap_or_default(),
            ascii: d
                .find_tag(Tag::GeoAsciiParamsTag)
                .ok()
                .flatten()
                .and_then(|v| v.into_string().ok())
                .unwrap_or_default(),
        }),
        _ => None,
    };
    let georef = transform.map(|mut t| {
        if pixel_is_point {
            t[0] -= 0.5 * (t[1] + t[2]);
            t[3] -= 0.5 * (t[4] + t[5]);
        }
        GeoRef {
            crs,
            transform: t,
            pixel_is_point,
            geokeys,
        }
    });
    let cell = match &georef {
        Some(g) if g.is_geographic() => {
            let (_, lat) = g.centre(w, h);
            g.transform[5].abs().max(g.transform[4].abs()) * metres_per_degree(lat).0
        }
        Some(g) => {
            let unit = match keys.linear_units {
                Some(9002) => 0.3048,
                Some(9003) => 1200.0 / 3937.0,
                _ => 1.0,
            };
            (g.transform[4].hypot(g.transform[5])) * unit
        }
        None => 1.0,
    };
    let cell = if cell.is_finite() && cell > 0.0 {
        cell
    } else {
        return Err(Error::decode(
            path,
            "the geotransform has a zero or invalid cell size",
        ));
    };
    let hf = Heightfield::new(w, h, data, cell)?.with_georef(georef);
    if voids.is_empty() {
        Ok(hf)
    } else {
        hf.with_voids(voids)
    }
}

/// Decodes every strip or tile, bands of chunks in parallel, each worker with
/// its own decoder over the same bytes.
fn decode_parallel(
    d: &mut Decoder<Cursor<&[u8]>>,
    bytes: &[u8],
    w: usize,
    h: usize,
    compression: u16,
    path: &Path,
) -> Result<Vec<f32>> {
    let err = |e| map_tiff_err(path, e);
    let (cw, ch) = d.chunk_dimensions();
    let (cw, ch) = (cw as usize, ch as usize);
    if cw == 0 || ch == 0 {
        return Err(Error::decode(path, "invalid TIFF: zero strip or tile size"));
    }
    let (across, count) = match d.get_chunk_type() {
        tiff::decoder::ChunkType::Strip => (1, d.strip_count().map_err(err)? as usize),
        tiff::decoder::ChunkType::Tile => (w.div_ceil(cw), d.tile_count().map_err(err)? as usize),
    };
    let bands = h.div_ceil(ch);
    if count != across * bands {
        return Err(Error::decode(
            path,
            format!("invalid TIFF: {count} chunks for a {w}×{h} grid of {cw}×{ch} chunks"),
        ));
    }
    // Deflate chunks' byte ranges, for their checksums.
    let deflated = if matches!(compression, 8 | 32946) {
        let (offsets, counts) = match d.get_chunk_type() {
            tiff::decoder::ChunkType::Strip => (Tag::StripOffsets, Tag::StripByteCounts),
            tiff::decoder::ChunkType::Tile => (Tag::TileOffsets, Tag::TileByteCounts),
        };
        let offsets = d.get_tag_u64_vec(offsets).map_err(err)?;
        let counts = d.get_tag_u64_vec(counts).map_err(err)?;
        if offsets.len() != count || counts.len() != count {
            return Err(Error::decode(
                path,
                "invalid TIFF: the chunks' offsets and byte counts do not match their number",
            ));
        }
        Some((offsets, counts))
    } else {
        None
    };
    let mut data = vec![0.0f32; w * h];
    data.par_chunks_mut(ch * w).enumerate().try_for_each_init(
        || {
            (
                Decoder::new(Cursor::new(bytes))
                    .map(|d| d.with_limits(decoder_limits()))
                    .ok(),
                Inflater::new(),
            )
        },
        |(dec, inflater), (band, out)| -> Result<()> {
            // The same bytes decoded once already, so this cannot fail.
            let dec = dec
                .as_mut()
                .ok_or_else(|| Error::decode(path, "invalid TIFF"))?;
            let rows = out.len() / w;
            for tx in 0..across {
                let idx = (band * across + tx) as u32;
                let (dw, dh) = dec.chunk_data_dimensions(idx);
                let (dw, dh) = (dw as usize, dh as usize);
                let x0 = tx * cw;
                if dh != rows || x0 + dw > w {
                    return Err(Error::decode(
                        path,
                        "invalid TIFF: chunk sizes do not tile the image",
                    ));
                }
                if let Some((offsets, counts)) = &deflated {
                    let k = idx as usize;
                    inflater.verify(bytes, offsets[k], counts[k], k, path)?;
                }
                let res = dec.read_chunk(idx).map_err(err)?;
                put_chunk(res, out, w, x0, dw, dh).map_err(|r| Error::decode(path, r))?;
            }
            Ok(())
        },
    )?;
    Ok(data)
}

/// What checks deflate chunks' zlib streams, one per worker (a fresh
/// inflater and buffer per chunk cost a file of many small strips dearly).
struct Inflater {
    z: flate2::Decompress,
    sink: Vec<u8>,
}

impl Inflater {
    fn new() -> Self {
        Inflater {
            z: flate2::Decompress::new(true),
            sink: vec![0u8; 1 << 16],
        }
    }

    /// Checks one deflate chunk's zlib stream to its end, Adler-32
    /// included: the TIFF decoder stops reading a chunk once it has its
    /// bytes, before the checksum, so a damaged chunk could decode to wrong
    /// heights without an error. Inflates into a small buffer that is
    /// thrown away.
    fn verify(
        &mut self,
        bytes: &[u8],
        offset: u64,
        count: u64,
        chunk: usize,
        path: &Path,
    ) -> Result<()> {
        let corrupt = |why: String| Error::decode(path, format!("deflate chunk {chunk}: {why}"));
        let start = usize::try_from(offset).map_err(|_| corrupt("beyond the file".into()))?;
        let end = usize::try_from(offset.saturating_add(count))
            .ok()
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| corrupt("runs past the end of the file".into()))?;
        let input = &bytes[start..end];
        let z = &mut self.z;
        z.reset(true);
        loop {
            let before = (z.total_in(), z.total_out());
            let at = z.total_in() as usize;
            let status = z
                .decompress(&input[at..], &mut self.sink, flate2::FlushDecompress::None)
                .map_err(|e| corrupt(format!("corrupt ({e})")))?;
            match status {
                flate2::Status::StreamEnd => return Ok(()),
                _ if (z.total_in(), z.total_out()) == before => {
                    return Err(corrupt("truncated (the stream does not end)".into()));
                }
                _ => {}
            }
        }
    }
}

/// Converts one decoded chunk (`dw`×`dh` samples) into `out` at column `x0`.
fn put_chunk(
    res: DecodingResult,
    out: &mut [f32],
    stride: usize,
    x0: usize,
    dw: usize,
    dh: usize,
) -> std::result::Result<(), String> {
    fn put<T: Copy>(
        v: &[T],
        out: &mut [f32],
        stride: usize,
        x0: usize,
        dw: usize,
        dh: usize,
        f: impl Fn(T) -> f32,
    ) -> std::result::Result<(), String> {
        if v.len() < dw * dh {
            return Err(format!("a chunk holds {} of {} samples", v.len(), dw * dh));
        }
        for r in 0..dh {
            let src = &v[r * dw..(r + 1) * dw];
            let dst = &mut out[r * stride + x0..r * stride + x0 + dw];
            for (o, &s) in dst.iter_mut().zip(src) {
                *o = f(s);
            }
        }
        Ok(())
    }
    use DecodingResult as D;
    match res {
        D::U8(v) => put(&v, out, stride, x0, dw, dh, f32::from),
        D::I8(v) => put(&v, out, stride, x0, dw, dh, f32::from),
        D::U16(v) => put(&v, out, stride, x0, dw, dh, f32::from),
        D::I16(v) => put(&v, out, stride, x0, dw, dh, f32::from),
        D::U32(v) => put(&v, out, stride, x0, dw, dh, |x| x as f32),
        D::I32(v) => put(&v, out, stride, x0, dw, dh, |x| x as f32),
        D::F32(v) => put(&v, out, stride, x0, dw, dh, |x| x),
        D::F64(v) => put(&v, out, stride, x0, dw, dh, |x| x as f32),
        D::F16(_) => Err("float16 samples are not supported".into()),
        D::U64(_) | D::I64(_) => Err("64-bit integer samples are not supported".into()),
    }
}

/// The GeoKey directory for `georef`: a user-defined CRS's as it was read
/// (its raster type set to `georef`'s), others from the EPSG code.
fn geokey_directory(georef: &GeoRef) -> Vec<u16> {
    if let Some(k) = &georef.geokeys {
        let mut dir = k.directory.clone();
        let raster = if georef.pixel_is_point {
            RASTER_PIXEL_IS_POINT
        } else {
            RASTER_PIXEL_IS_AREA
        };
        for e in dir.get_mut(4..).unwrap_or_default().chunks_exact_mut(4) {
            if e[0] == KEY_RASTER_TYPE && e[1] == 0 {
                e[3] = raster;
            }
        }
        return dir;
    }
    let mut keys: Vec<[u16; 4]> = Vec::new();
    let raster = if georef.pixel_is_point {
        RASTER_PIXEL_IS_POINT
    } else {
        RASTER_PIXEL_IS_AREA
    };
    match georef.crs {
        Some(crs) => {
            let code = crs
                .epsg
                .and_then(|c| u16::try_from(c).ok())
                .unwrap_or(USER_DEFINED);
            if crs.geographic {
                keys.push([KEY_MODEL_TYPE, 0, 1, MODEL_GEOGRAPHIC]);
                keys.push([KEY_RASTER_TYPE, 0, 1, raster]);
                keys.push([KEY_GEOGRAPHIC_TYPE, 0, 1, code]);
                keys.push([KEY_GEOG_ANGULAR_UNITS, 0, 1, 9102]);
            } else {
                keys.push([KEY_MODEL_TYPE, 0, 1, MODEL_PROJECTED]);
                keys.push([KEY_RASTER_TYPE, 0, 1, raster]);
                keys.push([KEY_PROJECTED_TYPE, 0, 1, code]);
                keys.push([KEY_PROJ_LINEAR_UNITS, 0, 1, 9001]);
            }
        }
        None => keys.push([KEY_RASTER_TYPE, 0, 1, raster]),
    }
    let mut dir = vec![1, 1, 0, keys.len() as u16];
    for k in keys {
        dir.extend_from_slice(&k);
    }
    dir
}

/// Writes a GeoTIFF.
pub fn write(hf: &Heightfield, path: &Path, options: &WriteOptions) -> Result<()> {
    if options.sample_type == SampleType::Int16 {
        super::check_int16_range(hf, path)?;
    }
    super::write_atomic(path, |w| {
        encode(hf, w, options).map_err(|e| Error::io(path, e))
    })
}

/// Encodes a GeoTIFF into any writer.
pub fn encode(hf: &Heightfield, w: &mut impl Write, options: &WriteOptions) -> std::io::Result<()> {
    let samples = match options.sample_type {
        SampleType::Float32 => Samples::F32,
        SampleType::Int16 => Samples::I16,
    };
    if options.cog {
        return encode_cog(hf, w, samples, options.compression);
    }
    let bytes = sample_bytes(hf.data(), samples, hf.void_count() > 0);
    let grid = Grid {
        width: hf.width(),
        height: hf.height(),
        samples,
        data: &bytes,
    };
    tiff_encode::encode(w, &grid, options.compression, geotags(hf))
}

/// The little-endian bytes of `data` as `samples`, with `voids` NaN
/// written as the nodata value (borrowed when they are the same: Float32
/// without voids on a little-endian machine).
fn sample_bytes(data: &[f32], samples: Samples, voids: bool) -> std::borrow::Cow<'_, [u8]> {
    if samples == Samples::F32 && cfg!(target_endian = "little") && !voids {
        return std::borrow::Cow::Borrowed(bytemuck::cast_slice(data));
    }
    let width = match samples {
        Samples::F32 => 4,
        Samples::I16 => 2,
    };
    let mut bytes = vec![0u8; data.len() * width];
    bytes
        .par_chunks_mut(width * 4096)
        .zip(data.par_chunks(4096))
        .for_each(|(out, vals)| match samples {
            Samples::F32 => {
                for (o, &v) in out.chunks_exact_mut(4).zip(vals) {
                    let v = if v.is_nan() { NODATA_OUT as f32 } else { v };
                    o.copy_from_slice(&v.to_le_bytes());
                }
            }
            Samples::I16 => {
                for (o, &v) in out.chunks_exact_mut(2).zip(vals) {
                    let v = if v.is_nan() {
                        NODATA_OUT as i16
                    } else {
                        v.round().clamp(-32767.0, 32767.0) as i16
                    };
                    o.copy_from_slice(&v.to_le_bytes());
                }
            }
        });
    std::borrow::Cow::Owned(bytes)
}

/// A Cloud-Optimized GeoTIFF of `hf`: the full grid and its overviews, each
/// half the last (rounded up), down to one tile, every cell the average of
/// the (up to 2×2) cells below it that are not voids, as GDAL's
/// `-r average`.
fn encode_cog(
    hf: &Heightfield,
    w: &mut impl Write,
    samples: Samples,
    compression: super::Compression,
) -> std::io::Result<()> {
    let mut levels: Vec<(Vec<f32>, usize, usize)> = Vec::new();
    let (mut lw, mut lh) = (hf.width(), hf.height());
    while lw > tiff_encode::COG_TILE || lh > tiff_encode::COG_TILE {
        let src = levels.last().map_or(hf.data(), |l| l.0.as_slice());
        let (nw, nh) = (lw.div_ceil(2), lh.div_ceil(2));
        let mut out = vec![0f32; nw * nh];
        out.par_chunks_mut(nw).enumerate().for_each(|(y, row)| {
            for (x, o) in row.iter_mut().enumerate() {
                let (mut sum, mut n) = (0f64, 0u32);
                for sy in 2 * y..(2 * y + 2).min(lh) {
                    for sx in 2 * x..(2 * x + 2).min(lw) {
                        let v = src[sy * lw + sx];
                        if !v.is_nan() {
                            sum += v as f64;
                            n += 1;
                        }
                    }
                }
                *o = if n == 0 {
                    f32::NAN
                } else {
                    (sum / n as f64) as f32
                };
            }
        });
        levels.push((out, nw, nh));
        (lw, lh) = (nw, nh);
    }
    let voids = hf.void_count() > 0;
    let bytes: Vec<std::borrow::Cow<'_, [u8]>> =
        std::iter::once(sample_bytes(hf.data(), samples, voids))
            .chain(levels.iter().map(|l| sample_bytes(&l.0, samples, voids)))
            .collect();
    let sizes = std::iter::once((hf.width(), hf.height())).chain(levels.iter().map(|l| (l.1, l.2)));
    let grids: Vec<Grid<'_>> = sizes
        .zip(&bytes)
        .map(|((width, height), data)| Grid {
            width,
            height,
            samples,
            data,
        })
        .collect();
    let overview_tags = if voids {
        vec![(42113, TagValue::Ascii(format!("{NODATA_OUT}")))]
    } else {
        Vec::new()
    };
    tiff_encode::encode_cog(w, &grids, compression, geotags(hf), overview_tags)
}

/// The GeoTIFF tags of `hf`: georeferencing, GeoKeys, nodata and software.
fn geotags(hf: &Heightfield) -> Vec<(u16, TagValue)> {
    let mut tags = vec![(
        305,
        TagValue::Ascii(concat!("styledem ", env!("CARGO_PKG_VERSION")).to_string()),
    )];
    // A grid without georeferencing still keeps its cell size: a local
    // transform (origin at the top-left corner, no CRS), as GDAL reads it.
    let local = GeoRef::local(hf.height(), hf.cell_size());
    let georef = hf
        .georef()
        .or((hf.cell_size() != 1.0 && hf.cell_size().is_finite()).then_some(&local));
    if let Some(g) = georef {
        let t = g.transform;
        // ModelPixelScale holds a north-up grid only: GDAL reads a negative
        // ScaleY as north-up too.
        if g.is_north_up() && t[1] > 0.0 && t[5] < 0.0 {
            let (mut x, mut y) = (t[0], t[3]);
            if g.pixel_is_point {
                x += 0.5 * t[1];
                y += 0.5 * t[5];
            }
            tags.push((33550, TagValue::Double(vec![t[1], -t[5], 0.0])));
            tags.push((33922, TagValue::Double(vec![0.0, 0.0, 0.0, x, y, 0.0])));
        } else {
            let mut t = t;
            if g.pixel_is_point {
                t[0] += 0.5 * (t[1] + t[2]);
                t[3] += 0.5 * (t[4] + t[5]);
            }
            tags.push((
                34264,
                TagValue::Double(vec![
                    t[1], t[2], 0.0, t[0], t[4], t[5], 0.0, t[3], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                    0.0, 1.0,
                ]),
            ));
        }
        tags.push((34735, TagValue::Short(geokey_directory(g))));
        if let Some(k) = &g.geokeys {
            if !k.doubles.is_empty() {
                tags.push((34736, TagValue::Double(k.doubles.clone())));
            }
            if !k.ascii.is_empty() {
                // The writer adds the terminating NUL.
                let ascii = k.ascii.strip_suffix('\0').unwrap_or(&k.ascii);
                tags.push((34737, TagValue::Ascii(ascii.to_string())));
            }
        }
    }
    if hf.void_count() > 0 {
        tags.push((42113, TagValue::Ascii(format!("{NODATA_OUT}"))));
    }
    tags
}
