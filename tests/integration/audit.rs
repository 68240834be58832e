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
        coworker::pipeline::audit::AUDIT_SCHEMA,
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

/// A CSV file as rows of (header -> value).
fn csv_rows(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let head: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_owned)
        .collect();
    lines
        .map(|l| {
            head.iter()
                .cloned()
                .zip(l.split(',').map(str::to_owned))
                .collect()
        })
        .collect()
}

fn num(r: &std::collections::HashMap<String, String>, k: &str) -> Option<f64> {
    r.get(k).and_then(|v| v.parse().ok())
}

/// The test bed: `simulate --record` writes the closed loop as a cell would
/// record it (worker, JointState at 125 Hz, /tf); `audit` of that recording
/// with the body and tool radii 0 and the same model must give simulate's
/// own figures per delivery, within the sampling difference: the worker at
/// 33 Hz against the simulation's 1 kHz (the end-point distance within 2
/// cm: relative speeds below 1.5 m/s over half a 30 ms period), the robot
/// at 125 Hz (its arrival, so the waiting time, within one sample period
/// plus two control steps, 10 ms). A delivery simulate finishes after the
/// worker has left is missed in the log, its late arrival kept. The
/// link-segment minimum never exceeds simulate's link-point minimum (+ the
/// same 2 cm).
#[test]
fn audit_of_a_simulated_recording_reproduces_simulate() {
    let d = tempfile::tempdir().expect("tmp");
    let (models, sim, out) = (d.path().join("m"), d.path().join("sim"), d.path().join("a"));
    let s = |p: &Path| p.to_str().expect("utf-8").to_owned();
    let o = common::run(&[
        "learn",
        "datasets/paper-cell",
        "--participant",
        "A",
        "--out",
        &s(&models),
    ]);
    assert_eq!(common::code(&o), 0, "{}", common::stderr(&o));
    let model = models.join("A/model_trial_09.json");
    let o = common::run(&[
        "simulate",
        "--model",
        &s(&model),
        "--dataset",
        "datasets/paper-cell",
        "--trials",
        "10,11,13",
        "--avoidance",
        "predicted",
        "--record-hz",
        "125",
        "--out",
        &s(&sim),
    ]);
    assert!(matches!(common::code(&o), 0 | 3), "{}", common::stderr(&o));
    let rec = sim.join("predicted_w100");
    assert!(
        rec.join("manifest.toml").is_file()
            && rec.join("A/trial_11.record/metadata.yaml").is_file()
    );
    // The cell with both radii 0: separation is the bare distance.
    let mut cell: toml::Table =
        toml::from_str(&std::fs::read_to_string(rec.join("cell.toml")).expect("cell"))
            .expect("toml");
    cell.entry("task")
        .or_insert(toml::Value::Table(Default::default()))
        .as_table_mut()
        .expect("table")
        .insert("body_radius_m".into(), 0.0.into());
    cell.entry("ssm")
        .or_insert(toml::Value::Table(Default::default()))
        .as_table_mut()
        .expect("table")
        .insert("tool_radius_m".into(), 0.0.into());
    let cell_path = d.path().join("cell0.toml");
    std::fs::write(&cell_path, toml::to_string(&cell).expect("toml")).expect("write");
    let o = common::run(&[
        "audit",
        &s(&rec),
        "--cell",
        &s(&cell_path),
        "--model",
        &s(&model),
        "--out",
        &s(&out),
    ]);
    assert!(matches!(common::code(&o), 0 | 3), "{}", common::stderr(&o));
    let sim_rows = csv_rows(&sim.join("segments.csv"));
    let (mut served, mut late) = (0, 0);
    for trial in ["10", "11", "13"] {
        let audit = csv_rows(&out.join(format!(
            "deliveries/participant=A/trial={trial}/deliveries.csv"
        )));
        for sr in sim_rows.iter().filter(|r| r["trial"] == trial) {
            let arrived = num(sr, "worker_arrived_s").expect("sim arrival");
            let started = num(sr, "started_s").expect("start");
            if arrived < started {
                // The worker was there before the delivery started: the
                // simulation counts its arrival from the start.
                continue;
            }
            let a = audit
                .iter()
                .find(|a| {
                    a["to"] == sr["to"]
                        && (num(a, "worker_arrived_s").expect("arrival") - arrived).abs() < 1e-3
                })
                .unwrap_or_else(|| {
                    panic!("trial {trial}: no audited delivery for {sr:?} in {audit:?}")
                });
            let reached = num(sr, "robot_reached_s").expect("sim finished");
            let got = num(a, "robot_reached_s")
                .unwrap_or_else(|| panic!("no arrival in {a:?} for {sr:?}"));
            assert!(
                (got - reached).abs() <= 0.010,
                "arrival {got} vs {reached}: {a:?} {sr:?}"
            );
            if reached <= num(a, "worker_left_s").expect("left") {
                served += 1;
                assert_eq!(a["missed"], "false", "{a:?}");
                let (w, ws) = (
                    num(a, "waiting_s").expect("wait"),
                    num(sr, "waiting_s").expect("wait"),
                );
                assert!((w - ws).abs() <= 0.010, "waiting {w} vs {ws}: {a:?} {sr:?}");
                let (e, es) = (
                    num(a, "min_end_distance_m").expect("d"),
                    num(sr, "min_distance_end_m").expect("d"),
                );
                assert!(
                    (e - es).abs() <= 0.02,
                    "end-point minimum {e} vs {es}: {a:?} {sr:?}"
                );
                let links = [
                    "min_distance_end_m",
                    "min_distance_elbow_m",
                    "min_distance_links_m",
                ]
                .iter()
                .map(|k| num(sr, k).expect("d"))
                .fold(f64::INFINITY, f64::min);
                let seg = num(a, "min_separation_m").expect("sep");
                assert!(
                    seg <= links + 0.02,
                    "segment minimum {seg} vs link points {links}"
                );
            } else {
                late += 1;
                assert_eq!(a["missed"], "true", "{a:?}");
            }
        }
    }
    assert!(served >= 4, "only {served} served deliveries compared");
    eprintln!("compared {served} served and {late} late deliveries");
    // With the model, the report draws the abnormality of the recordings
    // against the threshold the summary carries.
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("audit-summary.json")).expect("summary"),
    )
    .expect("json");
    let th = summary["abnormality_threshold_d2"]
        .as_f64()
        .expect("a_th,2");
    assert!(th > 0.0 && th.is_finite(), "{th}");
    let o = common::run(&["report", &s(&out)]);
    assert_eq!(common::code(&o), 0, "{}", common::stderr(&o));
    let md = std::fs::read_to_string(out.join("report/report.md")).expect("report.md");
    assert!(md.contains("](plots/audit_abnormality_1.svg)"), "{md}");
    let html = std::fs::read_to_string(out.join("report/index.html")).expect("index.html");
    assert!(html.contains("Abnormality (with the model)"));
    let svg = std::fs::read_to_string(out.join("report/plots/audit_abnormality_1.svg"))
        .expect("abnormality plot");
    assert!(svg.contains("a_th,2"), "threshold line missing");
}

/// The shipped audited example: two recordings of the paper cell written by
/// `simulate --record` (regular trial 10, irregular trial 11 with a close
/// pass), audited as a dataset into hive partitions, and the report renders
/// the audit.
#[test]
fn the_shipped_recorded_cell_audits_and_reports() {
    let d = tempfile::tempdir().expect("tmp");
    let out = d.path().join("audit");
    let o = common::run(&[
        "audit",
        "datasets/recorded-cell",
        "--viz",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(
        common::code(&o),
        3,
        "findings exist: {}",
        common::stderr(&o)
    );
    assert!(out
        .join("viz/participant=A/trial=11/audit.viz.mcap")
        .is_file());
    let s: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("audit-summary.json")).expect("summary"),
    )
    .expect("json");
    let r = s["recordings"].as_array().expect("recordings");
    assert_eq!(r.len(), 2);
    let (reg, irr) = (&r[0], &r[1]);
    assert_eq!(reg["partition"], "participant=A/trial=10");
    assert_eq!(irr["partition"], "participant=A/trial=11");
    for x in r {
        assert_eq!(x["deliveries"], 3, "{x}");
        assert!(
            x["robot_messages"].as_u64().expect("n") > 1500,
            "125 Hz for ~15 s: {x}"
        );
        assert_eq!(x["notes"].as_array().map(Vec::len), Some(0), "{x}");
    }
    // The irregular detour passes closer than anything in the regular trial.
    let sep = |x: &Value| x["min_separation_m"].as_f64().expect("sep");
    assert!(sep(irr) < 0.05 && sep(irr) < sep(reg), "{irr} vs {reg}");
    for t in ["series", "findings", "deliveries"] {
        assert!(
            out.join(t)
                .join("participant=A/trial=11/part.parquet")
                .is_file(),
            "{t}"
        );
    }
    let o = common::run(&["report", out.to_str().expect("utf-8")]);
    assert_eq!(common::code(&o), 0, "{}", common::stderr(&o));
    let md = std::fs::read_to_string(out.join("report/report.md")).expect("report.md");
    assert!(
        md.contains("Overall: FAIL") && md.contains("participant=A/trial=11"),
        "{md}"
    );
    assert!(out.join("report/plots/ssm_finding_1.svg").is_file());
    assert!(out.join("report/tables/recordings.csv").is_file());
}

/// The robot from TF (`[robot] link_frames`) on the shipped recordings:
/// the same separations as from the joints (the /tf link origins are the
/// forward kinematics; S_p differs only by the differentiated velocities,
/// deliveries where the differentiated speed hides a momentary rest), and a
/// broken chain names both frames.
#[test]
fn the_robot_from_tf_link_frames_matches_the_joints() {
    let d = tempfile::tempdir().expect("tmp");
    let s = |p: &Path| p.to_str().expect("utf-8").to_owned();
    let base = std::fs::read_to_string(common::root().join("datasets/recorded-cell/cell.toml"))
        .expect("cell");
    let cell = |frames: &str| {
        let p = d.path().join(format!("cell{}.toml", frames.len()));
        std::fs::write(&p, format!("{base}\n[robot]\nlink_frames = [{frames}]\n")).expect("write");
        p
    };
    let tf = cell(r#""arm_base", "forearm", "tool""#);
    let (a, b) = (d.path().join("tf"), d.path().join("joints"));
    let o = common::run(&[
        "audit",
        "datasets/recorded-cell",
        "--cell",
        &s(&tf),
        "--out",
        &s(&a),
    ]);
    assert_eq!(common::code(&o), 3, "{}", common::stderr(&o));
    let o = common::run(&["audit", "datasets/recorded-cell", "--out", &s(&b)]);
    assert_eq!(common::code(&o), 3, "{}", common::stderr(&o));
    let sum = |dir: &Path| -> Value {
        serde_json::from_str(
            &std::fs::read_to_string(dir.join("audit-summary.json")).expect("summary"),
        )
        .expect("json")
    };
    let (x, y) = (sum(&a), sum(&b));
    for (rx, ry) in x["recordings"]
        .as_array()
        .expect("r")
        .iter()
        .zip(y["recordings"].as_array().expect("r"))
    {
        let sep = |r: &Value| r["min_separation_m"].as_f64().expect("sep");
        // Between samples the joints interpolate along the arc, the TF
        // origins along the chord: under 0.1 mm at 125 Hz.
        assert!((sep(rx) - sep(ry)).abs() < 1e-4, "{rx} vs {ry}");
        assert_eq!(rx["samples"], ry["samples"]);
        // The findings are SSM intervals (separation against a protective
        // distance that grows with the robot's speed, here from TF positions
        // or from the joints): an interval that grazes its threshold within
        // that difference can split in two. The time below the separation
        // agrees to a sample, the count to one interval.
        let below = |r: &Value| r["time_below_min_separation_s"].as_f64().expect("below");
        assert!((below(rx) - below(ry)).abs() <= 0.0101, "{rx} vs {ry}");
        let n = |r: &Value| r["findings"].as_i64().expect("findings");
        assert!((n(rx) - n(ry)).abs() <= 1, "{rx} vs {ry}");
        assert!(n(rx) > 0, "the close pass is a finding either way: {rx}");
        assert!(rx["robot_messages"].as_u64().expect("n") > 1500);
    }
    let broken = cell(r#""arm_base", "gripper""#);
    let o = common::run(&[
        "audit",
        "datasets/recorded-cell",
        "--cell",
        &s(&broken),
        "--out",
        &s(&d.path().join("x")),
    ]);
    assert_eq!(common::code(&o), 1);
    let e = common::stderr(&o);
    assert!(
        e.contains("\"gripper\"") && e.contains("\"cell\"") && e.contains("link_frames"),
        "{e}"
    );
}
