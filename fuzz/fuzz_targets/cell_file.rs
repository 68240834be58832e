//! Cell file parser and checks: arbitrary text; a cell that passes its
//! checks has finite parameters and delivery targets.
#![no_main]

use coworker::io::cell_file;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(cell) = cell_file::parse(text, Path::new("fuzz-cell.toml")) {
        assert!(cell.dt_s().is_finite() && cell.dt_s() > 0.0);
        for i in 0..cell.positions().len() {
            if let Some(t) = cell.delivery_target(i) {
                assert!(t.x.is_finite() && t.y.is_finite());
            }
        }
        let _ = cell.cycle();
    }
});
