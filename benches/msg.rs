//! Schema-driven decoding (`io::msg`): one payload per iteration.
//!
//! - `point_stamped/fast`: the hand-written PointStamped decoder;
//!   `point_stamped/dynamic`: the same payload through its schema text and
//!   the message path `/worker.point` (what `--worker` costs for the type
//!   the fast path covers).
//! - `marker_array/positions`: a body-tracking MarkerArray of the tracker
//!   fixtures (3 bodies x 32 joints, Humble `Marker`), decoding only each
//!   marker's id and pose.position with `--person-id .id
//!   --person-id-divisor 100`; `marker_array/all_fields`: the same payload
//!   decoded completely.
//!
//! `scripts/bench_markers.py` times Python rosbags against the whole
//! `coworker export` process on a larger MarkerArray recording.

use coworker::io::cdr;
use coworker::io::msg::decode::{Decoder, Need, Wire};
use coworker::io::msg::path::{parse_relative, MessagePath};
use coworker::io::msg::schema::Schema;
use coworker::io::msg::{Extract, Positions, Selector};
use coworker::io::recording::for_each_topic_message;
use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};

fn marker_payload() -> (String, String, Vec<u8>) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/trackers/marker_array");
    let mut got = None;
    for_each_topic_message(&dir, 64 << 20, |ch, _, data| {
        if got.is_none() {
            got = Some((
                ch.schema_name.clone(),
                ch.schema_text.clone(),
                data.to_vec(),
            ));
        }
        Ok(())
    })
    .expect("fixture");
    got.expect("a message")
}

fn bench(c: &mut Criterion) {
    let m = cdr::PointStamped {
        header: cdr::Header {
            sec: 1_700_000_000,
            nanosec: 5,
            frame_id: "cell".into(),
        },
        point: [1.5, -2.25, 0.0],
    };
    let b = cdr::encode_point_stamped(&m);
    let sel = Selector {
        worker: MessagePath::parse("/worker.point").expect("path"),
        person_id: None,
        person_id_divisor: None,
    };
    let x = Extract::new(
        "geometry_msgs/msg/PointStamped",
        cdr::schema::POINT_STAMPED,
        Wire::Cdr,
        &sel,
        1000,
    )
    .expect("extract");
    let mut g = c.benchmark_group("point_stamped");
    g.throughput(Throughput::Elements(1));
    g.bench_function("fast", |bn| {
        bn.iter(|| cdr::decode_stamped_xy(black_box(&b)).expect("ok"))
    });
    let mut out = Positions::default();
    g.bench_function("dynamic", |bn| {
        bn.iter(|| {
            x.extract(black_box(&b), &mut out).expect("ok");
            out.items.len()
        })
    });
    g.finish();

    let (name, text, payload) = marker_payload();
    let sel = Selector {
        worker: MessagePath::parse("/body_tracking/markers.markers[:].pose.position")
            .expect("path"),
        person_id: Some((".id".into(), parse_relative(".id").expect("id"))),
        person_id_divisor: Some(100),
    };
    let x = Extract::new(&name, &text, Wire::Cdr, &sel, 100_000).expect("extract");
    let all = {
        let s = Schema::parse(&name, &text).expect("schema");
        Decoder::new(s.clone(), Need::all(&s), Wire::Cdr, 100_000)
    };
    let mut g = c.benchmark_group("marker_array");
    g.throughput(Throughput::Elements(1));
    g.bench_function("positions", |bn| {
        bn.iter(|| {
            x.extract(black_box(&payload), &mut out).expect("ok");
            out.items.len()
        })
    });
    g.bench_function("all_fields", |bn| {
        bn.iter(|| all.decode(black_box(&payload)).expect("ok"))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
