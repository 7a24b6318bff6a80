//! The graph engine: graph files, validation, evaluation and caching.
//!
//! So far this module holds the vocabulary every part of the engine shares:
//! the [`Value`] a node produces and its content [`Digest`], the key material of
//! the content-addressed cache (floats hashed by their bits). The RON format,
//! validation, the evaluator, the cache tiers and watch mode build on it.

use crate::heightfield::Heightfield;

/// A blake3 digest of a value's content.
pub type Digest = [u8; 32];

/// Bumped whenever the way values are hashed changes, so old cache entries
/// can never be mistaken for new ones.
pub const VALUE_HASH_VERSION: u32 = 1;

/// What a node produces.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Heightfield(Heightfield),
}

impl Value {
    /// The value's kind, as graph errors name it.
    pub fn kind(&self) -> &'static str {
        match self {
            Value::Heightfield(_) => "heightfield",
        }
    }

    /// The content digest: equal values have equal digests, whatever produced them.
    pub fn digest(&self) -> Digest {
        let mut h = blake3::Hasher::new();
        h.update(&VALUE_HASH_VERSION.to_le_bytes());
        h.update(self.kind().as_bytes());
        match self {
            Value::Heightfield(hf) => hash_heightfield(&mut h, hf),
        }
        *h.finalize().as_bytes()
    }
}

fn hash_heightfield(h: &mut blake3::Hasher, hf: &Heightfield) {
    h.update(&(hf.width() as u64).to_le_bytes());
    h.update(&(hf.height() as u64).to_le_bytes());
    h.update(&hf.cell_size().to_bits().to_le_bytes());
    match hf.georef() {
        Some(g) => {
            h.update(&[1]);
            for t in g.transform {
                h.update(&t.to_bits().to_le_bytes());
            }
            let crs = g.crs.map_or([0u8; 6], |c| {
                let e = c.epsg.unwrap_or(0).to_le_bytes();
                [1, c.geographic as u8, e[0], e[1], e[2], e[3]]
            });
            h.update(&crs);
            h.update(&[g.pixel_is_point as u8]);
        }
        None => {
            h.update(&[0]);
        }
    }
    let mut buf = Vec::with_capacity(hf.len() * 4);
    for v in hf.data() {
        buf.extend_from_slice(&v.to_bits().to_le_bytes());
    }
    h.update(&buf);
    match hf.voids() {
        Some(m) => {
            h.update(&[1]);
            let bits: Vec<u8> = m.iter().map(|&v| v as u8).collect();
            h.update(&bits);
        }
        None => {
            h.update(&[0]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
