//! The container formats factories record, written by an independent tool
//! (Python rosbags; see tests/fixtures/formats/README.md): rosbag2 sqlite3
//! (`.db3`, with and without compression), Humble-era `.db3` without
//! message definitions (read through the shipped ones), and ROS 1 bags
//! (uncompressed, bz2 and lz4 chunks, and one without index). The scenes
//! are the tracker fixtures', so every value is checked against the same
//! writer's values.

use super::common;
use super::trackers::{check_people, expected};
use coworker::io::people::Source;
use coworker::io::recording::{read_people, read_worker, ReadOptions};
use coworker::track::IssueKind;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn opts() -> ReadOptions {
    ReadOptions::from_cell(&coworker::cell::CellParams::default().check().expect("cell"))
}

fn fixture(rel: &str) -> PathBuf {
    common::root().join("tests/fixtures/formats").join(rel)
}

/// Each container of a scene: (label, path).
fn containers(name: &str) -> Vec<(String, PathBuf)> {
    [
        format!("db3/{name}"),
        format!("humble/{name}"),
        format!("ros1/{name}.bag"),
    ]
    .into_iter()
    .map(|rel| (rel.clone(), fixture(&rel)))
    .filter(|(_, p)| p.exists())
    .collect()
}

/// PoseArray, MarkerArray (bz2 chunks in ROS 1, a zstd-compressed file in
/// rosbag2) and People (a tracker type: from the file's definitions, or the
/// shipped ones in the Humble file): every person's every position as the
/// writer put it, from every container.
#[test]
fn every_container_decodes_to_the_writers_values() {
    let all = expected();
    let mut n = 0;
    for name in ["pose_array", "marker_array", "people", "tf_only"] {
        for (label, path) in containers(name) {
            let mut e = all[name].clone();
            if name == "pose_array" {
                // PoseArray has no ids: the first pose is the worker.
                e["worker_path"] = Value::from("/people/poses.poses[0].position");
                check_first_pose(&label, &path, &e);
            } else {
                check_people(&label, &path, &e);
            }
            n += 1;
        }
    }
    // 4 scenes x (db3, ros1) + humble pose_array, people, tf_only.
    assert_eq!(n, 11);
}

/// The first pose of every non-empty PoseArray message.
fn check_first_pose(label: &str, path: &Path, e: &Value) {
    let sel = coworker::io::msg::Selector {
        worker: coworker::io::msg::path::MessagePath::parse(e["worker_path"].as_str().expect("p"))
            .expect("path"),
        person_id: None,
        person_id_divisor: None,
    };
    let (people, issues, _) =
        read_people(path, &opts(), &Source::Path(sel)).unwrap_or_else(|e| panic!("{label}: {e}"));
    assert!(issues.is_empty(), "{label}: {issues:?}");
    assert_eq!(people.type_name, "geometry_msgs/msg/PoseArray", "{label}");
    let want: Vec<(u64, Vec<f64>)> = e["messages"]
        .as_array()
        .expect("messages")
        .iter()
        .filter_map(|m| {
            let first = m["items"].as_array()?.first()?.as_array()?.clone();
            Some((
                m["log_time_ns"].as_u64()?,
                first.iter().filter_map(Value::as_f64).collect(),
            ))
        })
        .collect();
    assert_eq!(people.tracks.len(), 1, "{label}");
    let got: Vec<(u64, Vec<f64>)> = people.tracks[0]
        .points
        .iter()
        .map(|p| (p.log_ns, p.xyz.to_vec()))
        .collect();
    assert_eq!(got, want, "{label}");
}

/// The worker as a plain PointStamped topic (the cell's default
/// `worker_topic`): the fast decoders, CDR and ROS 1, give the writer's
/// stamps and positions bit for bit.
#[test]
fn a_point_stamped_worker_reads_from_every_container() {
    let e: Value = serde_json::from_str(
        &std::fs::read_to_string(fixture("expected.json")).expect("expected.json"),
    )
    .expect("json");
    let msgs = e["point_stamped"]["messages"].as_array().expect("messages");
    let t0 = msgs[0]["stamp_ns"].as_i64().expect("stamp");
    for (label, path) in containers("point_stamped") {
        let w = read_worker(&path, &opts()).unwrap_or_else(|e| panic!("{label}: {e}"));
        assert!(w.issues.is_empty(), "{label}: {:?}", w.issues);
        assert_eq!(w.origin_ns, t0, "{label}");
        assert_eq!(w.samples.len(), msgs.len(), "{label}");
        for (s, m) in w.samples.iter().zip(msgs) {
            let xyz = m["xyz"].as_array().expect("xyz");
            let t = (m["stamp_ns"].as_i64().expect("stamp") - t0) as f64 * 1e-9;
            assert_eq!(
                (s.t_s, s.x, s.y),
                (t, xyz[0].as_f64().expect("x"), xyz[1].as_f64().expect("y")),
                "{label}"
            );
        }
    }
    assert_eq!(containers("point_stamped").len(), 3);
}

/// TF people (ROS4HRI ids + `body_<id>` frames, `/tf_static` latched in
/// ROS 1) and JointState: the same tracks and the same exported values as
/// the MCAP recording of the same scene, which the tracker tests check
/// against the writer.
#[test]
fn tf_people_and_joint_states_match_the_mcap_recording() {
    let o = {
        let toml = "[sensor]\nworker = \"tf:body_*\"\ncell_frame = \"world\"\n";
        ReadOptions::from_cell(
            &coworker::io::cell_file::parse(toml, Path::new("c.toml")).expect("cell"),
        )
    };
    let source = o.worker.as_ref().expect("tf").0.clone();
    let mcap = common::root().join("tests/fixtures/trackers/hri_ids_tf");
    let (want, _, _) = read_people(&mcap, &o, &source).expect("mcap");
    assert_eq!(want.tracks.len(), 3);
    for (label, path) in containers("hri_ids_tf") {
        let (got, issues, _) =
            read_people(&path, &o, &source).unwrap_or_else(|e| panic!("{label}: {e}"));
        assert!(issues.is_empty(), "{label}: {issues:?}");
        assert_eq!(got.tracks, want.tracks, "{label}");
    }
    let d = tempfile::tempdir().expect("tmp");
    let export = |rec: &Path, sub: &str| {
        let out = d.path().join(sub);
        let o = common::run(&[
            "export",
            rec.to_str().expect("utf-8"),
            "--path",
            "/joint_states.position[:]",
            "--path",
            "/joint_states.name[:]",
            "--out",
            out.to_str().expect("utf-8"),
        ]);
        assert_eq!(common::code(&o), 0, "{sub}: {}", common::stderr(&o));
        let mut files: Vec<(String, String)> = walk(&out)
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e == "csv"))
            .map(|p| {
                (
                    p.file_name().expect("name").to_string_lossy().into_owned(),
                    std::fs::read_to_string(&p).expect("csv"),
                )
            })
            .collect();
        files.sort();
        files
    };
    let want = export(
        &common::root().join("tests/fixtures/trackers/joint_state"),
        "mcap",
    );
    assert_eq!(want.len(), 2, "{want:?}");
    for (i, (label, path)) in containers("joint_state").into_iter().enumerate() {
        assert_eq!(export(&path, &format!("c{i}")), want, "{label}");
    }
}

fn walk(d: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(d).expect("dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// A ROS 1 bag whose recorder was killed (no index): every message read by
/// scanning, with a warning; `inspect` lists every container's topics.
#[test]
fn a_bag_without_index_reads_by_scanning_and_inspect_lists_every_kind() {
    let sel = |p: &str| {
        Source::Path(coworker::io::msg::Selector {
            worker: coworker::io::msg::path::MessagePath::parse(p).expect("path"),
            person_id: None,
            person_id_divisor: None,
        })
    };
    let s = sel("/people/poses.poses[0].position");
    let (whole, _, _) = read_people(&fixture("ros1/pose_array.bag"), &opts(), &s).expect("whole");
    let (cut, issues, _) =
        read_people(&fixture("ros1/pose_array_noindex.bag"), &opts(), &s).expect("no index");
    assert_eq!(cut.tracks, whole.tracks);
    assert_eq!(issues.len(), 1, "{issues:?}");
    assert_eq!(issues[0].kind, IssueKind::Truncated);
    assert!(
        issues[0].message.contains("no index"),
        "{}",
        issues[0].message
    );
    for (rel, ty) in [
        (
            "ros1/marker_array.bag",
            "visualization_msgs/msg/MarkerArray",
        ),
        ("db3/marker_array", "visualization_msgs/msg/MarkerArray"),
        ("humble/people", "people_msgs/msg/People"),
        ("humble/people/people.db3", "people_msgs/msg/People"),
    ] {
        let o = common::run(&["inspect", fixture(rel).to_str().expect("utf-8"), "--json"]);
        assert_eq!(common::code(&o), 0, "{rel}: {}", common::stderr(&o));
        let v: Value = serde_json::from_slice(&o.stdout).expect("json");
        let topics = v["topics"].as_array().or_else(|| v[0]["topics"].as_array());
        let found = topics
            .expect("topics")
            .iter()
            .any(|t| t["type"] == ty && t["count"] == 30);
        assert!(found, "{rel}: {v}");
    }
}

/// A Humble file whose type the shipped library lacks: the error names the
/// topic and says where definitions go; a cell's msg_paths supplies them.
#[test]
fn a_type_without_definition_is_named_and_msg_paths_supply_it() {
    let d = tempfile::tempdir().expect("tmp");
    let bag = d.path().join("bag");
    copy_dir(&fixture("humble/people"), &bag);
    // Rename the type in the copy to one nobody ships.
    let db = bag.join("people.db3");
    {
        let c = rusqlite::Connection::open(&db).expect("open");
        c.execute("UPDATE topics SET type = 'acme_msgs/msg/Crowd'", [])
            .expect("rename");
    }
    let toml = "[sensor]\nworker = \"/people.people[:].position\"\nperson_id = \".name\"\n";
    let o = ReadOptions::from_cell(
        &coworker::io::cell_file::parse(toml, &d.path().join("cell.toml")).expect("cell"),
    );
    let source = o.worker.as_ref().expect("path").0.clone();
    let err = read_people(&bag, &o, &source)
        .expect_err("no definition")
        .to_string();
    assert!(
        err.contains("/people") && err.contains("acme_msgs"),
        "{err}"
    );
    let msgs = d.path().join("msgs/acme_msgs/msg");
    std::fs::create_dir_all(&msgs).expect("dir");
    std::fs::write(
        msgs.join("Crowd.msg"),
        "std_msgs/Header header\npeople_msgs/Person[] people\n",
    )
    .expect("w");
    let toml = format!("{toml}msg_paths = [\"msgs\"]\n");
    let o = ReadOptions::from_cell(
        &coworker::io::cell_file::parse(&toml, &d.path().join("cell.toml")).expect("cell"),
    );
    let (people, _, _) = read_people(&bag, &o, &source).expect("with msg_paths");
    assert_eq!(people.tracks.len(), 3);
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("dir");
    for e in std::fs::read_dir(from).expect("dir").flatten() {
        std::fs::copy(e.path(), to.join(e.file_name())).expect("copy");
    }
}

/// Cuts and bit flips of every container: a clear error or the complete
/// messages before the cut, never a panic; a cut ROS 1 bag keeps a prefix
/// of the messages that grows with the cut.
#[test]
fn cut_and_flipped_files_fail_clearly_or_salvage_a_prefix() {
    let d = tempfile::tempdir().expect("tmp");
    let s = Source::Path(coworker::io::msg::Selector {
        worker: coworker::io::msg::path::MessagePath::parse("/people/poses.poses[0].position")
            .expect("path"),
        person_id: None,
        person_id_divisor: None,
    });
    let full = |p: &Path| read_people(p, &opts(), &s).map(|r| r.0.tracks);
    for src in [
        fixture("ros1/pose_array.bag"),
        fixture("humble/pose_array/pose_array.db3"),
    ] {
        let bytes = std::fs::read(&src).expect("read");
        let ext = src.extension().expect("ext").to_string_lossy().into_owned();
        let whole = full(&src).expect("whole");
        let whole_pts = &whole[0].points;
        let mut last = 0;
        let step = (bytes.len() / 60).max(1);
        for cut in (16..bytes.len()).step_by(step) {
            let p = d.path().join(format!("cut.{ext}"));
            std::fs::write(&p, &bytes[..cut]).expect("write");
            match read_people(&p, &opts(), &s) {
                Ok((people, issues, _)) => {
                    let pts = people
                        .tracks
                        .first()
                        .map(|t| t.points.clone())
                        .unwrap_or_default();
                    assert_eq!(pts[..], whole_pts[..pts.len()], "{ext} cut at {cut}");
                    assert!(
                        !issues.is_empty(),
                        "{ext} cut at {cut}: no truncation issue"
                    );
                    if ext == "bag" {
                        assert!(pts.len() >= last, "{ext} cut at {cut}");
                        last = pts.len();
                    }
                }
                Err(e) => {
                    let m = e.to_string();
                    assert!(m.contains("cut."), "{ext} cut at {cut}: {m}");
                }
            }
        }
        for i in (0..bytes.len()).step_by(step) {
            let mut b = bytes.clone();
            b[i] ^= 0x55;
            let p = d.path().join(format!("flip.{ext}"));
            std::fs::write(&p, &b).expect("write");
            if let Err(e) = read_people(&p, &opts(), &s) {
                assert!(e.to_string().contains("flip."), "{e}");
            }
        }
    }
}
