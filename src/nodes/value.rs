//! Values: what nodes produce. A value has a [`ValueType`], a canonical byte
//! serialisation (the on-disk cache entry) and a content [`Digest`], the
//! blake3 hash of that serialisation: equal values have equal digests, whatever
//! produced them, and floats are hashed by their bits.

use crate::error::{Error, Result};
use crate::heightfield::{Crs, GeoKeyDirectory, GeoRef, Heightfield, check_size};
use crate::nets::{Feature, Latent};
use crate::terrain::tiling::{Layout, Tiling};

use crate::digest::Digest;

/// Bumped whenever the serialisation (and so every digest) changes, so old
/// cache entries can never be mistaken for new ones.
pub const VALUE_FORMAT_VERSION: u32 = 3;

const MAGIC: &[u8; 6] = b"SDVAL\0";

/// The type of a value, as inputs declare what they accept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ValueType {
    Heightfield,
    /// A W+ latent of one model.
    Latent,
    /// Half-overlapping patches of a heightfield, with their layout.
    Tiling,
}

impl ValueType {
    pub fn name(self) -> &'static str {
        match self {
            ValueType::Heightfield => "heightfield",
            ValueType::Latent => "latent",
            ValueType::Tiling => "tiling",
        }
    }
}

impl std::fmt::Display for ValueType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What a node produces.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Heightfield(Heightfield),
    Latent(Latent),
    Tiling(Tiling),
}

impl Value {
    pub fn value_type(&self) -> ValueType {
        match self {
            Value::Heightfield(_) => ValueType::Heightfield,
            Value::Latent(_) => ValueType::Latent,
            Value::Tiling(_) => ValueType::Tiling,
        }
    }

    /// The value's kind, as graph errors name it.
    pub fn kind(&self) -> &'static str {
        self.value_type().name()
    }

    pub fn as_heightfield(&self) -> Option<&Heightfield> {
        match self {
            Value::Heightfield(h) => Some(h),
            _ => None,
        }
    }

    pub fn as_tiles(&self) -> Option<&Tiling> {
        match self {
            Value::Tiling(t) => Some(t),
            _ => None,
        }
    }

    pub fn as_latent(&self) -> Option<&Latent> {
        match self {
            Value::Latent(l) => Some(l),
            _ => None,
        }
    }

    /// Approximate size in memory, for the cache's byte bound.
    pub fn size_bytes(&self) -> usize {
        match self {
            Value::Heightfield(h) => h.len() * 5 + 128,
            Value::Latent(l) => {
                let f = l
                    .feature
                    .as_ref()
                    .map_or(0, |f| (f.x.len() + f.img.len()) * 4 + 16);
                l.ws.len() * 4 + f + 160
            }
            Value::Tiling(t) => t.patches.iter().map(|p| p.len() * 5 + 128).sum::<usize>() + 160,
        }
    }

    /// The canonical serialisation.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(self.size_bytes());
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&VALUE_FORMAT_VERSION.to_le_bytes());
        match self {
            Value::Heightfield(hf) => {
                b.push(1);
                write_heightfield(&mut b, hf);
            }
            Value::Tiling(t) => {
                b.push(3);
                let l = &t.layout;
                for n in [l.patch, l.nx, l.ny, l.width, l.height, t.patches.len()] {
                    b.extend_from_slice(&(n as u64).to_le_bytes());
                }
                b.extend_from_slice(&t.cell_size.to_bits().to_le_bytes());
                write_georef(&mut b, t.georef.as_ref());
                for p in &t.patches {
                    write_heightfield(&mut b, p);
                }
            }
            Value::Latent(l) => {
                b.push(2);
                b.extend_from_slice(&l.model);
                b.extend_from_slice(&(l.num_ws as u64).to_le_bytes());
                b.extend_from_slice(&(l.w_dim as u64).to_le_bytes());
                b.extend_from_slice(&l.range.0.to_bits().to_le_bytes());
                b.extend_from_slice(&l.range.1.to_bits().to_le_bytes());
                write_georef(&mut b, l.georef.as_ref());
                for v in &l.ws {
                    b.extend_from_slice(&v.to_bits().to_le_bytes());
                }
                match &l.feature {
                    None => b.push(0),
                    Some(f) => {
                        b.push(1);
                        b.extend_from_slice(&(f.res as u64).to_le_bytes());
                        b.extend_from_slice(&(f.channels as u64).to_le_bytes());
                        for v in f.x.iter().chain(&f.img) {
                            b.extend_from_slice(&v.to_bits().to_le_bytes());
                        }
                    }
                }
            }
        }
        b
    }

    /// Reads a value back from [`Self::to_bytes`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Value> {
        let bad = |why: &str| Error::parameter(format!("corrupt cache entry: {why}"));
        let mut r = Reader { b: bytes, at: 0 };
        if r.take(6).ok_or_else(|| bad("short"))? != MAGIC {
            return Err(bad("bad magic"));
        }
        if r.u32().ok_or_else(|| bad("short"))? != VALUE_FORMAT_VERSION {
            return Err(bad("other format version"));
        }
        match r.u8() {
            Some(1) => {
                let hf = read_heightfield(&mut r)?;
                if r.at != bytes.len() {
                    return Err(bad("trailing bytes"));
                }
                Ok(Value::Heightfield(hf))
            }
            Some(3) => {
                let short = || bad("short");
                let mut n = [0usize; 6];
                for v in &mut n {
                    *v = r.u64().ok_or_else(short)? as usize;
                }
                let [patch, nx, ny, width, height, count] = n;
                let cell_size = f64::from_bits(r.u64().ok_or_else(short)?);
                let georef = read_georef(&mut r).ok_or_else(short)?;
                if count != nx.saturating_mul(ny) || count > 1 << 20 {
                    return Err(bad("tile count does not match the layout"));
                }
                let mut patches = Vec::with_capacity(count);
                for _ in 0..count {
                    patches.push(read_heightfield(&mut r)?);
                }
                if r.at != bytes.len() {
                    return Err(bad("trailing bytes"));
                }
                Ok(Value::Tiling(Tiling {
                    layout: Layout {
                        patch,
                        nx,
                        ny,
                        width,
                        height,
                    },
                    patches,
                    cell_size,
                    georef,
                }))
            }
            Some(2) => {
                let short = || bad("short");
                let mut model = [0u8; 32];
                model.copy_from_slice(r.take(32).ok_or_else(short)?);
                let num_ws = r.u64().ok_or_else(short)? as usize;
                let w_dim = r.u64().ok_or_else(short)? as usize;
                let lo = f32::from_bits(r.u32().ok_or_else(short)?);
                let hi = f32::from_bits(r.u32().ok_or_else(short)?);
                let georef = read_georef(&mut r).ok_or_else(short)?;
                let n = num_ws
                    .checked_mul(w_dim)
                    .filter(|&n| n <= 1 << 24)
                    .ok_or_else(|| bad("latent too large"))?;
                let floats = |r: &mut Reader, n: usize| -> Result<Vec<f32>> {
                    let raw = r.take(n * 4).ok_or_else(short)?;
                    Ok(raw
                        .chunks_exact(4)
                        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect())
                };
                let ws = floats(&mut r, n)?;
                let feature = match r.u8() {
                    Some(0) => None,
                    Some(1) => {
                        let res = r.u64().ok_or_else(short)? as usize;
                        let channels = r.u64().ok_or_else(short)? as usize;
                        let cells = res
                            .checked_mul(res)
                            .filter(|&c| c <= 1 << 20)
                            .ok_or_else(|| bad("feature too large"))?;
                        let nx = cells
                            .checked_mul(channels)
                            .filter(|&n| n <= 1 << 24)
                            .ok_or_else(|| bad("feature too large"))?;
                        let x = floats(&mut r, nx)?;
                        let img = floats(&mut r, cells)?;
                        Some(Feature {
                            res,
                            channels,
                            x,
                            img,
                        })
                    }
                    _ => return Err(short()),
                };
                if r.at != bytes.len() {
                    return Err(bad("trailing bytes"));
                }
                Ok(Value::Latent(Latent {
                    model,
                    num_ws,
                    w_dim,
                    ws,
                    range: (lo, hi),
                    georef,
                    feature,
                }))
            }
            _ => Err(bad("unknown value kind")),
        }
    }

    /// The content digest: blake3 of the canonical serialisation.
    pub fn digest(&self) -> Digest {
        *blake3::hash(&self.to_bytes()).as_bytes()
    }
}

impl crate::graph::EngineValue for Value {
    type Type = ValueType;
    const FORMAT: u32 = VALUE_FORMAT_VERSION;

    fn value_type(&self) -> ValueType {
        Value::value_type(self)
    }
    fn to_bytes(&self) -> Vec<u8> {
        Value::to_bytes(self)
    }
    fn from_bytes(bytes: &[u8]) -> Result<Value> {
        Value::from_bytes(bytes)
    }
    fn size_bytes(&self) -> usize {
        Value::size_bytes(self)
    }
}

fn write_heightfield(b: &mut Vec<u8>, hf: &Heightfield) {
    b.extend_from_slice(&(hf.width() as u64).to_le_bytes());
    b.extend_from_slice(&(hf.height() as u64).to_le_bytes());
    b.extend_from_slice(&hf.cell_size().to_bits().to_le_bytes());
    write_georef(b, hf.georef());
    for v in hf.data() {
        b.extend_from_slice(&v.to_bits().to_le_bytes());
    }
    match hf.voids() {
        Some(m) => {
            b.push(1);
            b.extend(m.iter().map(|&v| v as u8));
        }
        None => b.push(0),
    }
}

/// The digest of one heightfield's canonical bytes, as a value (without
/// building the value): per-patch cache keys use it.
pub fn heightfield_digest(hf: &Heightfield) -> Digest {
    let mut b = Vec::with_capacity(hf.len() * 4 + 128);
    b.extend_from_slice(MAGIC);
    b.extend_from_slice(&VALUE_FORMAT_VERSION.to_le_bytes());
    b.push(1);
    write_heightfield(&mut b, hf);
    *blake3::hash(&b).as_bytes()
}

fn read_heightfield(r: &mut Reader<'_>) -> Result<Heightfield> {
    let bad = |why: &str| Error::parameter(format!("corrupt cache entry: {why}"));
    let short = || bad("short");
    let w = r.u64().ok_or_else(short)?;
    let h = r.u64().ok_or_else(short)?;
    let n = check_size(w, h).map_err(|e| bad(&e))?;
    let cell = f64::from_bits(r.u64().ok_or_else(short)?);
    let georef = read_georef(r).ok_or_else(short)?;
    let raw = r.take(n * 4).ok_or_else(short)?;
    let data: Vec<f32> = raw
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let mut hf = Heightfield::new(w as usize, h as usize, data, cell)?.with_georef(georef);
    if r.u8().ok_or_else(short)? == 1 {
        let m = r.take(n).ok_or_else(short)?;
        hf = hf.with_voids(m.iter().map(|&v| v != 0).collect())?;
    }
    Ok(hf)
}

fn write_georef(b: &mut Vec<u8>, georef: Option<&GeoRef>) {
    match georef {
        Some(g) => {
            b.push(1);
            for t in g.transform {
                b.extend_from_slice(&t.to_bits().to_le_bytes());
            }
            match g.crs {
                Some(c) => {
                    // 2: a CRS with its GeoTIFF keys after it (1 before
                    // them, so that values without keep their bytes).
                    b.push(if g.geokeys.is_some() { 2 } else { 1 });
                    b.push(c.geographic as u8);
                    match c.epsg {
                        Some(e) => {
                            b.push(1);
                            b.extend_from_slice(&e.to_le_bytes());
                        }
                        None => b.push(0),
                    }
                    if let Some(k) = &g.geokeys {
                        b.extend_from_slice(&(k.directory.len() as u64).to_le_bytes());
                        for v in &k.directory {
                            b.extend_from_slice(&v.to_le_bytes());
                        }
                        b.extend_from_slice(&(k.doubles.len() as u64).to_le_bytes());
                        for v in &k.doubles {
                            b.extend_from_slice(&v.to_bits().to_le_bytes());
                        }
                        b.extend_from_slice(&(k.ascii.len() as u64).to_le_bytes());
                        b.extend_from_slice(k.ascii.as_bytes());
                    }
                }
                None => b.push(0),
            }
            b.push(g.pixel_is_point as u8);
        }
        None => b.push(0),
    }
}

/// `None` when the bytes run out; `Some(None)` for no georeferencing.
fn read_georef(r: &mut Reader<'_>) -> Option<Option<GeoRef>> {
    Some(match r.u8()? {
        1 => {
            let mut t = [0.0; 6];
            for v in &mut t {
                *v = f64::from_bits(r.u64()?);
            }
            let (crs, geokeys) = match r.u8()? {
                tag @ (1 | 2) => {
                    let geographic = r.u8()? == 1;
                    let epsg = match r.u8()? {
                        1 => Some(r.u32()?),
                        _ => None,
                    };
                    let keys = if tag == 2 {
                        let n = usize::try_from(r.u64()?).ok()?;
                        let raw = r.take(n.checked_mul(2)?)?;
                        let directory = raw
                            .chunks_exact(2)
                            .map(|c| u16::from_le_bytes([c[0], c[1]]))
                            .collect();
                        let n = usize::try_from(r.u64()?).ok()?;
                        let raw = r.take(n.checked_mul(8)?)?;
                        let doubles = raw
                            .chunks_exact(8)
                            .map(|c| {
                                let mut a = [0u8; 8];
                                a.copy_from_slice(c);
                                f64::from_bits(u64::from_le_bytes(a))
                            })
                            .collect();
                        let n = usize::try_from(r.u64()?).ok()?;
                        let ascii = String::from_utf8(r.take(n)?.to_vec()).ok()?;
                        Some(GeoKeyDirectory {
                            directory,
                            doubles,
                            ascii,
                        })
                    } else {
                        None
                    };
                    (Some(Crs { epsg, geographic }), keys)
                }
                _ => (None, None),
            };
            let pixel_is_point = r.u8()? == 1;
            Some(GeoRef {
                crs,
                transform: t,
                pixel_is_point,
                geokeys,
            })
        }
        _ => None,
    })
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.b.get(self.at..self.at.checked_add(n)?)?;
        self.at += n;
        Some(s)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take(1).map(|s| s[0])
    }
    fn u32(&mut self) -> Option<u32> {
        self.take(4)
            .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn u64(&mut self) -> Option<u64> {
        self.take(8).map(|s| {
            let mut a = [0u8; 8];
            a.copy_from_slice(s);
            u64::from_le_bytes(a)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latents_round_trip_and_differ_by_model() {
        let l = Latent {
            model: [7; 32],
            num_ws: 2,
            w_dim: 3,
            ws: vec![0.5, -1.0, 2.0, 0.0, -0.0, 3.25],
            range: (10.0, 900.0),
            georef: Some(GeoRef {
                crs: Some(Crs::from_epsg(32633)),
                transform: [1.0, 540.0, 0.0, 2.0, 0.0, -540.0],
                pixel_is_point: true,
                geokeys: None,
            }),
            feature: None,
        };
        let v = Value::Latent(l.clone());
        assert_eq!(Value::from_bytes(&v.to_bytes()).unwrap(), v);
        let mut other = l.clone();
        other.model[0] = 8;
        assert_ne!(Value::Latent(other).digest(), v.digest());
        let bytes = v.to_bytes();
        assert!(Value::from_bytes(&bytes[..bytes.len() - 1]).is_err());

        // With a feature correction: it round-trips, and its bits count.
        let mut f = l.clone();
        f.feature = Some(Feature {
            res: 2,
            channels: 3,
            x: (0..12).map(|i| i as f32 * 0.25 - 1.0).collect(),
            img: vec![0.5, -0.5, 0.0, 2.0],
        });
        let fv = Value::Latent(f.clone());
        assert_eq!(Value::from_bytes(&fv.to_bytes()).unwrap(), fv);
        assert_ne!(fv.digest(), v.digest());
        let mut g = f.clone();
        g.feature.as_mut().unwrap().img[2] = -0.0;
        assert_ne!(Value::Latent(g).digest(), fv.digest());
        let bytes = fv.to_bytes();
        assert!(Value::from_bytes(&bytes[..bytes.len() - 4]).is_err());
    }

    #[test]
    fn digest_follows_content_bits() {
        let a = Heightfield::new(2, 1, vec![1.0, 2.0], 30.0).unwrap();
        let b = Heightfield::new(2, 1, vec![1.0, 2.0], 30.0).unwrap();
        let c = Heightfield::new(2, 1, vec![1.0, -0.0], 30.0).unwrap();
        let d = Heightfield::new(2, 1, vec![1.0, 0.0], 30.0).unwrap();
        let e = Heightfield::new(1, 2, vec![1.0, 2.0], 30.0).unwrap();
        let dg = |hf: &Heightfield| Value::Heightfield(hf.clone()).digest();
        assert_eq!(dg(&a), dg(&b));
        assert_ne!(dg(&c), dg(&d), "floats are hashed by their bits");
        assert_ne!(dg(&a), dg(&e));
    }

    #[test]
    fn serialisation_round_trips_and_rejects_corruption() {
        let hf = Heightfield::new(3, 2, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 90.0)
            .unwrap()
            .with_georef(Some(GeoRef {
                crs: Some(Crs::from_epsg(32611)),
                transform: [1.0, 90.0, 0.0, 2.0, 0.0, -90.0],
                pixel_is_point: true,
                geokeys: Some(GeoKeyDirectory {
                    directory: vec![1, 1, 0, 1, 1024, 0, 1, 1],
                    doubles: vec![33.5, -0.0],
                    ascii: "a user-defined CRS|".into(),
                }),
            }))
            .with_voids(vec![false, true, false, false, false, false])
            .unwrap();
        let v = Value::Heightfield(hf);
        let bytes = v.to_bytes();
        let back = Value::from_bytes(&bytes).unwrap();
        assert_eq!(back.digest(), v.digest());
        assert!(Value::from_bytes(&bytes[..bytes.len() - 1]).is_err());
        let mut huge = bytes.clone();
        huge[11..19].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(Value::from_bytes(&huge).is_err());
    }
}
