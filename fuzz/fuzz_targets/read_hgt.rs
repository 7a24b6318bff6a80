//! The SRTM `.hgt` reader on arbitrary bytes and tile names: errors, no panics.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|input: (&str, &[u8])| {
    let (name, data) = input;
    let name: String = name.chars().take(16).collect();
    let _ = styledem::io::hgt::read_bytes(data, std::path::Path::new(&format!("{name}.hgt")));
});
