//! Parquet table reader (trajectory, simulation, plan and report tables):
//! arbitrary bytes through the format/version probe and the read. A
//! readable table must carry coworker's format key.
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
    // polars panics on some corrupt metadata; coworker catches that panic
    // (io::panic_guard) and reports a corrupt file. Only a panic outside the
    // guard is a crash here.
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        std::panic::set_hook(Box::new(|info| {
            if !coworker::io::panic_guard::is_quiet() {
                eprintln!("{info}");
                std::process::abort();
            }
        }))
    });
    let p = path();
    std::fs::write(p, data).expect("write input");
    if let Ok(df) = read_parquet(p, "coworker.trajectory", 1) {
        let _ = df.height();
    }
});
