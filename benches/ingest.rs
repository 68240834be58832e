//! Ingest: decode 1 M `geometry_msgs/msg/PointStamped` from a rosbag2 (MCAP,
//! zstd chunks) recording into worker samples.
//!
//! The recording is written once to `target/bench-data/ingest-1m/` so that
//! `scripts/bench_rosbags.py target/bench-data/ingest-1m` times Python rosbags
//! on the same file in the same sitting.

use coworker::cell::CellParams;
use coworker::io::recording::{read_worker, ReadOptions};
use coworker::io::{cdr, rosbag2};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::path::PathBuf;

const N: usize = 1_000_000;

fn recording() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-data/ingest-1m");
    if dir.join("metadata.yaml").is_file() {
        return dir;
    }
    let topic = rosbag2::TopicSpec {
        name: "/worker/position".into(),
        type_name: "geometry_msgs/msg/PointStamped".into(),
        definition: cdr::schema::POINT_STAMPED.into(),
    };
    let msgs: Vec<(usize, u64, Vec<u8>)> = (0..N)
        .map(|i| {
            let ns = 1_767_603_600_000_000_000u64 + i as u64 * 30_000_000;
            let (sec, nanosec) = cdr::ns_to_time(ns as i64);
            let t = i as f64 * 0.03;
            let m = cdr::PointStamped {
                header: cdr::Header {
                    sec,
                    nanosec,
                    frame_id: "cell".into(),
                },
                point: [(t * 0.5).sin() * 1.2, 0.9 + 0.1 * (t * 0.3).cos(), 0.0],
            };
            (0, ns, cdr::encode_point_stamped(&m))
        })
        .collect();
    rosbag2::write_bag(&dir, &[topic], &msgs).expect("write bench recording");
    dir
}

fn ingest(c: &mut Criterion) {
    let dir = recording();
    let opts = ReadOptions::from_cell(&CellParams::default().check().expect("cell"));
    let mut g = c.benchmark_group("ingest");
    g.sample_size(10);
    g.throughput(Throughput::Elements(N as u64));
    g.bench_function("point_stamped_1m_rosbag2_zstd", |b| {
        b.iter(|| {
            let w = read_worker(&dir, &opts).expect("read");
            assert_eq!(w.samples.len(), N);
            w
        })
    });
    g.finish();
}

criterion_group!(benches, ingest);
criterion_main!(benches);
