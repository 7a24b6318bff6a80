//! The graph parser and validator on arbitrary text: errors with a location,
//! never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    let path = std::path::Path::new("fuzz.ron");
    if let Ok(g) = styledem::nodes::parse(path, text) {
        let _ = styledem::graph::validate::validate(&g);
        let _ = styledem::graph::validate::check_export_paths(&g, false);
    } else if let Err(e) = styledem::nodes::parse(path, text) {
        let _ = e.line_col();
        let _ = e.to_string();
    }
});
