//! Recordings written by independent tools (Python `rosbags` 0.11.9 and
//! `mcap` + `mcap-ros2-support`, see tests/fixtures/interop/README.md) decode
//! exactly: every message, every field, bit for bit.

use coworker::io::cdr;
use coworker::io::recording::for_each_topic_message;
use serde_json::Value;
use std::path::Path;

fn fixtures() -> (std::path::PathBuf, Value) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/interop");
    let text = std::fs::read_to_string(dir.join("expected.json")).expect("expected.json");
    (dir, serde_json::from_str(&text).expect("json"))
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn fv(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(f).collect()
}

fn bits(a: &[f64]) -> Vec<u64> {
    a.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn every_fixture_decodes_exactly() {
    let (dir, expected) = fixtures();
    let fixtures = expected.as_object().expect("object");
    assert_eq!(
        fixtures.len(),
        6,
        "three rosbags bags and three mcap_ros2 files"
    );
    for (name, topics) in fixtures {
        let path = dir.join(name);
        let mut seen: std::collections::BTreeMap<String, Vec<(u64, Vec<u8>)>> = Default::default();
        let issues = for_each_topic_message(&path, 1 << 24, |ch, t, data| {
            seen.entry(ch.topic.clone())
                .or_default()
                .push((t, data.to_vec()));
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(issues.is_empty(), "{name}: {issues:?}");
        let topics = topics.as_object().expect("topics");
        assert_eq!(seen.len(), topics.len(), "{name}: topic count");
        for (topic, msgs) in topics {
            let msgs = msgs.as_array().expect("msgs");
            let mut got = seen
                .remove(topic)
                .unwrap_or_else(|| panic!("{name}: no {topic}"));
            got.sort_by_key(|m| m.0);
            assert_eq!(got.len(), msgs.len(), "{name} {topic}: count");
            for (i, (m, (t, data))) in msgs.iter().zip(&got).enumerate() {
                let ctx = format!("{name} {topic} #{i}");
                assert_eq!(
                    *t,
                    m["log_time_ns"].as_u64().expect("u64"),
                    "{ctx}: log time"
                );
                let stamp = (
                    m["stamp_sec"].as_i64().expect("sec"),
                    m["stamp_nanosec"].as_u64().expect("ns"),
                );
                let frame = m["frame_id"].as_str().expect("frame");
                match topic.as_str() {
                    "/worker/position" => {
                        let d = cdr::decode_point_stamped(data)
                            .unwrap_or_else(|e| panic!("{ctx}: {e}"));
                        assert_eq!(
                            (d.header.sec as i64, d.header.nanosec as u64),
                            stamp,
                            "{ctx}"
                        );
                        assert_eq!(d.header.frame_id, frame, "{ctx}");
                        assert_eq!(
                            bits(&d.point),
                            bits(&[f(&m["x"]), f(&m["y"]), f(&m["z"])]),
                            "{ctx}"
                        );
                        let (s, x, y, z) = cdr::decode_stamped_xy(data).expect("fast path");
                        assert_eq!(s, stamp.0 * 1_000_000_000 + stamp.1 as i64, "{ctx}");
                        assert_eq!(bits(&[x, y, z]), bits(&d.point), "{ctx}");
                    }
                    "/worker/pose" => {
                        let d =
                            cdr::decode_pose_stamped(data).unwrap_or_else(|e| panic!("{ctx}: {e}"));
                        assert_eq!(
                            (d.header.sec as i64, d.header.nanosec as u64),
                            stamp,
                            "{ctx}"
                        );
                        assert_eq!(d.header.frame_id, frame, "{ctx}");
                        let want: Vec<f64> = ["px", "py", "pz", "qx", "qy", "qz", "qw"]
                            .iter()
                            .map(|k| f(&m[*k]))
                            .collect();
                        let mut have = d.position.to_vec();
                        have.extend_from_slice(&d.orientation);
                        assert_eq!(bits(&have), bits(&want), "{ctx}");
                    }
                    "/arm/joint_states" => {
                        let d =
                            cdr::decode_joint_state(data).unwrap_or_else(|e| panic!("{ctx}: {e}"));
                        assert_eq!(
                            (d.header.sec as i64, d.header.nanosec as u64),
                            stamp,
                            "{ctx}"
                        );
                        assert_eq!(d.header.frame_id, frame, "{ctx}");
                        let names: Vec<String> = m["name"]
                            .as_array()
                            .expect("names")
                            .iter()
                            .map(|v| v.as_str().expect("s").to_owned())
                            .collect();
                        assert_eq!(d.name, names, "{ctx}");
                        assert_eq!(bits(&d.position), bits(&fv(&m["position"])), "{ctx}");
                        assert_eq!(bits(&d.velocity), bits(&fv(&m["velocity"])), "{ctx}");
                        assert_eq!(bits(&d.effort), bits(&fv(&m["effort"])), "{ctx}");
                    }
                    other => panic!("unexpected topic {other}"),
                }
            }
        }
    }
}

#[test]
fn worker_track_reads_from_every_fixture_with_pose_accepted() {
    let (dir, expected) = fixtures();
    for name in expected.as_object().expect("object").keys() {
        let path = dir.join(name);
        let mut opts = coworker::io::recording::ReadOptions::from_cell(
            &coworker::cell::CellParams::default().check().expect("cell"),
        );
        let w = coworker::io::recording::read_worker(&path, &opts)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(w.samples.len(), 60, "{name}");
        opts.worker_topic = "/worker/pose".into();
        let w = coworker::io::recording::read_worker(&path, &opts)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(w.samples.len(), 20, "{name}");
        opts.worker_topic = "/arm/joint_states".into();
        let e = coworker::io::recording::read_worker(&path, &opts).expect_err("wrong type");
        let m = e.to_string();
        assert!(
            m.contains(name) && m.contains("sensor_msgs/msg/JointState") && m.contains("expected"),
            "{m}"
        );
    }
}
