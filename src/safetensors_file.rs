//! Writing safetensors files with a deterministic header: the same tensors
//! and metadata always give the same bytes (the `safetensors` crate keeps
//! metadata in a `HashMap`, whose order changes from run to run). Reading uses
//! the `safetensors` crate.

use std::collections::BTreeMap;

/// Serialises `(name, dtype, shape, little-endian bytes)` tensors, in the order
/// given, with string metadata, to the safetensors format: an 8-byte header
/// length, a JSON header padded with spaces to 8 bytes, then the data.
pub fn serialize(
    tensors: &[(&str, &str, Vec<usize>, &Vec<u8>)],
    meta: &BTreeMap<&str, String>,
) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    header.insert(
        "__metadata__".into(),
        serde_json::Value::Object(
            meta.iter()
                .map(|(k, v)| (k.to_string(), serde_json::Value::String(v.clone())))
                .collect(),
        ),
    );
    let mut offset = 0usize;
    for (name, dtype, shape, data) in tensors {
        header.insert(
            name.to_string(),
            serde_json::json!({
                "dtype": dtype,
                "shape": shape,
                "data_offsets": [offset, offset + data.len()],
            }),
        );
        offset += data.len();
    }
    let mut json = serde_json::to_vec(&serde_json::Value::Object(header)).unwrap_or_default();
    while !json.len().is_multiple_of(8) {
        json.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + json.len() + offset);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    for (_, _, _, data) in tensors {
        out.extend_from_slice(data);
    }
    out
}
