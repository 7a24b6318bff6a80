//! RAW 16-bit little-endian heightmaps (`.r16`, `.raw`), row-major, north row
//! first, as Unity and Unreal import them, with the JSON sidecar of
//! [`super::sidecar`]. Without a sidecar the grid must be square and the reader
//! must state the range and the cell size ([`sidecar::Stated`]).

use std::path::Path;

use super::sidecar::{self, Sidecar};
use crate::error::{Error, Result};
use crate::heightfield::{Heightfield, check_size};

/// Reads a RAW heightmap (bytes of `path`), using its sidecar when given.
pub fn read_bytes(
    bytes: &[u8],
    path: &Path,
    sc: Option<Sidecar>,
    stated: &sidecar::Stated,
) -> Result<Heightfield> {
    if !bytes.len().is_multiple_of(2) {
        return Err(Error::decode(
            path,
            format!(
                "{} bytes is not a whole number of 16-bit samples",
                bytes.len()
            ),
        ));
    }
    let n = bytes.len() / 2;
    let (w, h) = match &sc {
        Some(sc) => {
            check_size(sc.width as u64, sc.height as u64).map_err(|r| Error::limits(path, r))?;
            if sc.width * sc.height != n {
                return Err(Error::decode(
                    path,
                    format!(
                        "the sidecar says {}×{} ({} bytes) but the file has {} bytes",
                        sc.width,
                        sc.height,
                        sc.width * sc.height * 2,
                        bytes.len()
                    ),
                ));
            }
            (sc.width, sc.height)
        }
        None => {
            let side = (n as f64).sqrt().round() as usize;
            if side * side != n || n == 0 {
                return Err(Error::decode(
                    path,
                    format!(
                        "{} bytes is not a square 16-bit grid and there is no sidecar {}",
                        bytes.len(),
                        sidecar::sidecar_path(path).display()
                    ),
                ));
            }
            (side, side)
        }
    };
    let codes: Vec<u16> = bytes
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    super::png16::from_codes(w, h, &codes, sc, stated, path)
}

/// Writes a RAW heightmap and its sidecar.
pub fn write(hf: &Heightfield, path: &Path) -> Result<()> {
    super::require_no_voids(hf, path, "RAW 16-bit")?;
    let (codes, sc) = sidecar::quantise(hf);
    let mut bytes = Vec::with_capacity(codes.len() * 2);
    for c in &codes {
        bytes.extend_from_slice(&c.to_le_bytes());
    }
    super::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(&bytes).map_err(|e| Error::io(path, e))
    })?;
    sidecar::write(path, &sc)
}
