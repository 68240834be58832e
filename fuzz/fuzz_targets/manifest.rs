//! Dataset manifest parser and trial selection: arbitrary text.
#![no_main]

use coworker::io::manifest::Manifest;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(m) = Manifest::parse(text, Path::new("fuzz-manifest.toml")) {
        let _ = m.participants();
        let _ = m.to_toml();
    }
    let _ = coworker::io::manifest::parse_indices(text);
});
