//! Content digests (blake3), which every layer may use: the engine keys its
//! cache by them, latents carry their model's, the model store names model
//! directories by them.

/// A blake3 digest.
pub type Digest = [u8; 32];

/// Hex form of a digest.
pub fn hex(d: &Digest) -> String {
    d.iter().map(|b| format!("{b:02x}")).collect()
}
