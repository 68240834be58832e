//! Recording reader: arbitrary bytes as an `.mcap` file through the same
//! `inspect` and `read_worker` the CLI calls. Errors are fine; panics,
//! aborts and unbounded allocations are not.
#![no_main]

use coworker::cell::PositionType;
use coworker::io::csv_track::CsvSpec;
use coworker::io::recording::{inspect, read_worker, ReadOptions};
use libfuzzer_sys::fuzz_target;
use std::path::PathBuf;
use std::sync::OnceLock;

fn path() -> &'static PathBuf {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("coworker-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp dir");
        dir.join("input.mcap")
    })
}

fuzz_target!(|data: &[u8]| {
    let p = path();
    std::fs::write(p, data).expect("write input");
    let opts = ReadOptions {
        worker_topic: "/worker/position".into(),
        worker_type: PositionType::PointStamped,
        record_length_limit: 1 << 20,
        csv: CsvSpec::default(),
    };
    if let Ok(w) = read_worker(p, &opts) {
        assert_eq!(w.messages, w.samples.len());
        let _ = coworker::track::prepare(&w.samples, 0.03, 5.0);
    }
    let _ = inspect(p, &opts, 0.03, 5.0);
});
