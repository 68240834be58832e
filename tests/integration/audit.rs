//! `audit` end to end on a recording written with coworker's own rosbag2
//! writer: a still arm stretched along x (end point at 1.1 m) and a worker
//! walking straight at it, so the separation, the protective distance and
//! the one finding are known by hand; the hive-partitioned outputs read
//! back; bad robot input is a clear error.

use super::common;
use coworker::io::cdr;
use coworker::io::msg::library::Library;
use coworker::io::rosbag2::{write_bag, TopicSpec};
use serde_json::Value;
use std::path::Path;

/// The worker at 10 Hz from x = 3.1 m to 1.3 m (1 m/s), then standing
/// until 2.5 s; the arm's joints at 125 Hz for 3 s, named `names`.
fn recording(dir: &Path, names: [&str; 2]) {
    let t0 = 1_700_000_000_000_000_000u64;
    let mut msgs: Vec<(usize, u64, Vec<u8>)> = Vec::new();
    for k in 0..=25u64 {
        let x = if k <= 18 { 3.1 - 0.1 * k as f64 } else { 1.3 };
        let t = t0 + k * 100_000_000;
        let (sec, nanosec) = cdr::ns_to_time(t as i64);
        let m = cdr::PointStamped {
            header: cdr::Header {
                sec,
                nanosec,
                frame_id: "cell".into(),
            },
            point: [x, 0.0, 0.0],
        };
        msgs.push((0, t, cdr::encode_point_stamped(&m)));
    }
    for k in 0..=375u64 {
        let t = t0 + k * 8_000_000;
        let (sec, nanosec) = cdr::ns_to_time(t as i64);
        let m = cdr::JointState {
            header: cdr::Header {
                sec,
                nanosec,
                frame_id: String::new(),
            },
            name: vec!["gripper".into(), names[1].into(), names[0].into()],
            position: vec![0.5, 0.0, 0.0],
            velocity: vec![0.0, 0.0, 0.0],
            effort: vec![],
        };
        msgs.push((1, t, cdr::encode_joint_state(&m)));
    }
    msgs.sort_by_key(|m| m.1);
    let lib = Library::shipped();
    let topics = [
        TopicSpec {
            name: "/worker/position".into(),
            type_name: "geometry_msgs/msg/PointStamped".into(),
            definition: cdr::schema::POINT_STAMPED.into(),
        },
        TopicSpec {
            name: "/arm/joint_states".into(),
            type_name: "sensor_msgs/msg/JointState".into(),
            definition: lib
                .full_text("sensor_msgs/msg/JointState")
                .expect("shipped"),
        },
    ];
    write_bag(dir, &topics, &msgs).expect("bag");
}

#[test]
fn a_walk_at_a_still_arm_gives_the_finding_worked_by_hand() {
    let d = tempfile::tempdir().expect("tmp");
    let rec = d.path().join("walk");
    recording(&rec, ["shoulder", "elbow"]);
    let out = d.path().join("audit");
    // A minimum separation off the walk's 0.1 m grid (the default 0.3 m
    // falls exactly on x = 1.7).
    let cell = d.path().join("cell.toml");
    std::fs::write(&cell, "[task]\nmin_separation_m = 0.25\n").expect("cell");
    let o = common::run(&[
        "audit",
        rec.to_str().expect("utf-8"),
        "--cell",
        cell.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    // A finding: exit 3.
    assert_eq!(common::code(&o), 3, "{}", common::stderr(&o));
    let s: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("audit-summary.json")).expect("summary"),
    )
    .expect("json");
    assert_eq!(s["format"], "coworker.audit-summary");
    let r = &s["recordings"][0];
    assert_eq!(r["partition"], "recording=walk");
    assert_eq!(r["samples"], 26);
    assert_eq!(r["robot_messages"], 376);
    // Separation x - 1.1 - 0.2 (body) - 0.1 (tool): at x = 1.3, -0.1 m.
    assert!(
        (r["min_separation_m"].as_f64().expect("min") + 0.1).abs() < 1e-9,
        "{r}"
    );
    // The default SSM ("iso"): S_p = 1.6 * 0.1 + 0.05 + 0.01 = 0.22 m, so a
    // violation from x = 1.6 (1.5 s) to the end (2.5 s); the worst margin
    // is at the closest point, -0.1 - 0.22.
    assert_eq!(r["findings"], 1, "{r}");
    // Below task.min_separation_m (0.25 m): separation < 0.25 from x = 1.6
    // (k = 15) on; samples 15..24 each count 0.1 s until the next, the last
    // (k = 25) none: 1.0 s.
    assert!(
        (r["time_below_min_separation_s"].as_f64().expect("below") - 1.0).abs() < 1e-9,
        "{r}"
    );
    assert!(
        (r["worst_margin_m"].as_f64().expect("worst") + 0.32).abs() < 1e-9,
        "{r}"
    );
    let csv =
        std::fs::read_to_string(out.join("findings/recording=walk/findings.csv")).expect("csv");
    let row: Vec<&str> = csv.lines().nth(1).expect("row").split(',').collect();
    assert_eq!(&row[..3], ["worker", "1.500", "2.500"], "{csv}");
    // The series reads back through the same Parquet reader, one row a sample.
    let t = coworker::io::table::read_parquet(
        &out.join("series/recording=walk/part.parquet"),
        "coworker.audit",
        1,
    )
    .expect("series");
    assert_eq!(t.height(), 26);
    let sep = t.column("separation_m").expect("col").f64().expect("f64");
    assert!((sep.get(0).expect("first") - (3.1 - 1.4)).abs() < 1e-9);
    // A second run refuses to overwrite; --force replaces.
    let again = common::run(&[
        "audit",
        rec.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(common::code(&again), 1);
    assert!(common::stderr(&again).contains("--force"));
}

#[test]
fn missing_joints_and_topics_are_named() {
    let d = tempfile::tempdir().expect("tmp");
    let rec = d.path().join("named");
    recording(&rec, ["j1", "j2"]);
    let out = d.path().join("a");
    let o = common::run(&[
        "audit",
        rec.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(common::code(&o), 1);
    let e = common::stderr(&o);
    assert!(
        e.contains("\"shoulder\"") && e.contains("gripper, j2, j1"),
        "{e}"
    );
    let cell = d.path().join("cell.toml");
    std::fs::write(&cell, "[sensor]\njoint_topic = \"/robot/joints\"\n").expect("cell");
    let o = common::run(&[
        "audit",
        rec.to_str().expect("utf-8"),
        "--cell",
        cell.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(common::code(&o), 1);
    let e = common::stderr(&o);
    assert!(
        e.contains("/robot/joints") && e.contains("/arm/joint_states"),
        "{e}"
    );
}
