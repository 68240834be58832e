//! Parquet table reader (trajectory, simulation, plan and report tables):
//! arbitrary bytes through the format/version probe and the read.
#![no_main]

use coworker::io::table::read_parquet;
use libfuzzer_sys::fuzz_target;
use std::path::PathBuf;
use std::sync::OnceLock;

fn path() -> &'static PathBuf {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("coworker-fuzz-pq-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp dir");
        dir.join("input.parquet")
    })
}

fuzz_target!(|data: &[u8]| {
    let p = path();
    std::fs::write(p, data).expect("write input");
    let _ = read_parquet(p, "coworker.trajectory", 1);
});
