//! 16-bit grayscale PNG heightmaps with a JSON sidecar (see [`super::sidecar`]).
//! 8-bit grayscale PNGs are read too (a painted heightmap: code 255 is the
//! range's top). Without a sidecar the reader must state the range and the
//! cell size ([`sidecar::Stated`]).

use std::io::Cursor;
use std::path::Path;

use super::sidecar::{self, Sidecar};
use crate::error::{Error, Result};
use crate::heightfield::{Heightfield, check_size};

/// Reads a grayscale PNG (a painted sketch or mask): width, height, codes,
/// and the largest code of its bit depth (255 or 65535).
pub fn read_gray(path: &Path) -> Result<(usize, usize, Vec<u16>, u16)> {
    let bytes = super::read_file(path).map_err(|e| Error::io(path, e))?;
    let (w, h, codes, depth) = decode_gray(&bytes, path)?;
    let max = if depth == png::BitDepth::Sixteen {
        u16::MAX
    } else {
        255
    };
    Ok((w, h, codes, max))
}

/// Decodes a grayscale PNG into its codes (8-bit codes are widened to 0..255).
pub fn decode_gray(bytes: &[u8], path: &Path) -> Result<(usize, usize, Vec<u16>, png::BitDepth)> {
    let mut decoder = png::Decoder::new_with_limits(
        Cursor::new(bytes),
        png::Limits {
            bytes: (crate::heightfield::MAX_CELLS as usize).saturating_mul(2),
        },
    );
    decoder.set_transformations(png::Transformations::IDENTITY);
    let header = decoder
        .read_header_info()
        .map_err(|e| Error::decode(path, format!("invalid PNG: {e}")))?;
    let (w, h) = (header.width as usize, header.height as usize);
    let (color, depth) = (header.color_type, header.bit_depth);
    check_size(w as u64, h as u64).map_err(|r| Error::limits(path, r))?;
    if color != png::ColorType::Grayscale {
        return Err(Error::unsupported(
            path,
            format!("PNG colour type {color:?} (heightmaps are single-channel grayscale)"),
        ));
    }
    if !matches!(depth, png::BitDepth::Eight | png::BitDepth::Sixteen) {
        return Err(Error::unsupported(path, format!("PNG bit depth {depth:?}")));
    }
    let mut reader = decoder
        .read_info()
        .map_err(|e| Error::decode(path, format!("invalid PNG: {e}")))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| Error::limits(path, "PNG too large"))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| Error::decode(path, format!("invalid PNG: {e}")))?;
    let buf = &buf[..info.buffer_size()];
    let codes: Vec<u16> = match depth {
        png::BitDepth::Sixteen => buf
            .chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect(),
        _ => buf.iter().map(|&b| b as u16).collect(),
    };
    if codes.len() != w * h {
        return Err(Error::decode(path, "PNG image data is truncated"));
    }
    Ok((w, h, codes, depth))
}

/// Reads a PNG heightmap (bytes of `path`), using its sidecar when given
/// and what the reader stated.
pub fn read_bytes(
    bytes: &[u8],
    path: &Path,
    sc: Option<Sidecar>,
    stated: &sidecar::Stated,
) -> Result<Heightfield> {
    let (w, h, mut codes, depth) = decode_gray(bytes, path)?;
    if depth != png::BitDepth::Sixteen {
        // 0..255 onto 0..65535 exactly.
        codes.iter_mut().for_each(|c| *c *= 257);
    }
    from_codes(w, h, &codes, sc, stated, path)
}

/// Builds a heightfield from 16-bit codes, its sidecar if any and what the
/// reader stated.
pub(crate) fn from_codes(
    w: usize,
    h: usize,
    codes: &[u16],
    sc: Option<Sidecar>,
    stated: &sidecar::Stated,
    path: &Path,
) -> Result<Heightfield> {
    let sc = sidecar::resolve(sc, stated, w, h, path)?;
    if (sc.width, sc.height) != (w, h) {
        return Err(Error::decode(
            &sidecar::sidecar_path(path),
            format!(
                "sidecar says {}×{} but the heightmap is {w}×{h}",
                sc.width, sc.height
            ),
        ));
    }
    Ok(
        Heightfield::new(w, h, sidecar::dequantise(codes, &sc), sc.cell_size_m)?
            .with_georef(sc.georef),
    )
}

/// Encodes `codes` (row-major, `width`×`height`) as a 16-bit grayscale PNG
/// into `w`; errors name `path`.
pub(crate) fn encode(
    w: impl std::io::Write,
    codes: &[u16],
    width: usize,
    height: usize,
    path: &Path,
) -> Result<()> {
    let bytes: Vec<u8> = codes.iter().flat_map(|c| c.to_be_bytes()).collect();
    let err = |e: png::EncodingError| Error::encode(path, e.to_string());
    let mut enc = png::Encoder::new(w, width as u32, height as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    enc.set_compression(png::Compression::Fast);
    let mut writer = enc.write_header().map_err(err)?;
    writer.write_image_data(&bytes).map_err(err)?;
    writer.finish().map_err(err)
}

/// Writes a 16-bit PNG and its sidecar.
pub fn write(hf: &Heightfield, path: &Path) -> Result<()> {
    super::require_no_voids(hf, path, "16-bit PNG")?;
    let (codes, sc) = sidecar::quantise(hf);
    super::write_atomic(path, |w| encode(w, &codes, hf.width(), hf.height(), path))?;
    sidecar::write(path, &sc)
}
