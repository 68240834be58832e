//! Tracker recordings written by an independent tool (Python rosbags, with
//! custom message types registered from their definitions; see
//! tests/fixtures/trackers/README.md): every message decoded from the
//! recording's own schema text, positions and person ids found by message
//! path, checked value by value against what the writing tool put in.

use super::common;
use coworker::io::msg::path::{parse_relative, MessagePath, PersonId};
use coworker::io::msg::Selector;
use coworker::io::people::{choose, Choice, Source};
use coworker::io::recording::{read_people, ReadOptions};
use coworker::io::RecordingError;
use serde_json::Value;
use std::collections::BTreeMap;

pub fn expected() -> serde_json::Map<String, Value> {
    let p = common::root().join("tests/fixtures/trackers/expected.json");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(p).expect("expected.json")).expect("json");
    v.as_object().expect("object").clone()
}

fn opts() -> ReadOptions {
    ReadOptions::from_cell(&coworker::cell::CellParams::default().check().expect("cell"))
}

fn selector(e: &Value) -> Selector {
    let id = e["person_id_path"]
        .as_str()
        .map(|p| (p.to_string(), parse_relative(p).expect("id path")));
    Selector {
        worker: MessagePath::parse(e["worker_path"].as_str().expect("path")).expect("parses"),
        person_id: id,
        person_id_divisor: e["person_id_divisor"].as_i64(),
    }
}

fn id_of(v: &Value, divisor: Option<i64>) -> PersonId {
    match v {
        Value::String(s) => PersonId::Text(s.clone()),
        v => PersonId::Int(
            v.as_i64()
                .expect("integer id")
                .div_euclid(divisor.unwrap_or(1)),
        ),
    }
}

/// Every array fixture: one track per person, each position equal to the
/// writer's (averaged over a body's joints for skeleton markers), the
/// person missing from messages 10-14 and everyone from 20-21 recorded as
/// losses, never as positions.
#[test]
fn every_tracker_type_decodes_to_the_writers_values() {
    let all = expected();
    let mut checked = 0;
    for name in [
        "marker_array",
        "people",
        "position_measurement_array",
        "tracked_persons",
        "zed_objects",
        "tf_only",
    ] {
        let e = &all[name];
        let dir = common::root()
            .join("tests/fixtures/trackers")
            .join(e["dir"].as_str().expect("dir"));
        check_people(name, &dir, e);
        checked += 1;
    }
    assert_eq!(checked, 6);
}

/// Reads the people of fixture `name` from `dir` (any container) and checks
/// every position, id, loss and stamp against the writer's values `e`.
pub fn check_people(name: &str, dir: &std::path::Path, e: &Value) {
    let sel = selector(e);
    let (people, issues, _) = read_people(dir, &opts(), &Source::Path(sel.clone()))
        .unwrap_or_else(|err| panic!("{name}: {err}"));
    assert!(issues.is_empty(), "{name}: {issues:?}");
    assert_eq!(
        people.type_name,
        e["type"].as_str().expect("type"),
        "{name}"
    );
    let msgs = e["messages"].as_array().expect("messages");
    assert_eq!(people.messages, msgs.len(), "{name}");
    // The writer's values, per person: (log time, mean position).
    let div = sel.person_id_divisor;
    let mut want: BTreeMap<PersonId, Vec<(u64, [f64; 3], usize)>> = BTreeMap::new();
    for m in msgs {
        let log = m["log_time_ns"].as_u64().expect("log time");
        for it in m["items"].as_array().expect("items") {
            let it = it.as_array().expect("item");
            let id = id_of(&it[0], div);
            let p = [0, 1, 2].map(|k| it[k + 1].as_f64().expect("coordinate"));
            let v = want.entry(id).or_default();
            match v.last_mut() {
                Some((t, sum, n)) if *t == log => {
                    *n += 1;
                    for k in 0..3 {
                        sum[k] += p[k];
                    }
                }
                _ => v.push((log, p, 1)),
            }
        }
    }
    assert_eq!(people.tracks.len(), want.len(), "{name}: persons");
    for t in &people.tracks {
        let id = t.id.clone().expect("id");
        let w = &want[&id];
        assert_eq!(t.points.len(), w.len(), "{name} {id}");
        for (p, (log, sum, n)) in t.points.iter().zip(w) {
            assert_eq!(p.log_ns, *log, "{name} {id}");
            for (k, (got, s)) in p.xyz.iter().zip(sum).enumerate() {
                let mean = s / *n as f64;
                let tol = if *n == 1 { 0.0 } else { 1e-12 };
                assert!(
                    (got - mean).abs() <= tol,
                    "{name} {id} {k}: {got} vs {mean}"
                );
            }
        }
        // Losses: inside the person's span, the messages without them.
        let present: Vec<u64> = w.iter().map(|x| x.0).collect();
        let lost = msgs
            .iter()
            .map(|m| m["log_time_ns"].as_u64().expect("t"))
            .filter(|t| {
                *t > present[0] && *t < *present.last().expect("last") && !present.contains(t)
            })
            .count();
        assert_eq!(t.lost_ns.len(), lost, "{name} {id}");
    }
    // The stamps are the headers' where the type has one (the
    // markers' own for MarkerArray, which has no root header).
    if let Some(s) = msgs[0]["stamp_ns"].as_i64().filter(|_| name != "tf_only") {
        let first = people
            .tracks
            .iter()
            .flat_map(|t| &t.points)
            .find(|p| p.log_ns == msgs[0]["log_time_ns"].as_u64().expect("t"));
        assert_eq!(first.and_then(|p| p.stamp_ns), Some(s), "{name}");
    }
}

/// `auto` picks the person who stays at the working positions; an id picks
/// that person; a missing id names the ones seen.
#[test]
fn the_worker_is_chosen_by_id_or_by_the_working_positions() {
    let all = expected();
    let e = &all["people"];
    let dir = common::root().join("tests/fixtures/trackers/people");
    let (people, _, _) = read_people(&dir, &opts(), &Source::Path(selector(e))).expect("reads");
    let (t, note) = choose(&people, &Choice::Id("bob".into()), &[], &dir).expect("bob");
    assert_eq!(t.id, Some(PersonId::Text("bob".into())));
    assert!(note.contains("person bob of 3"), "{note}");
    // A working position on carol's path: auto chooses carol.
    let c = people
        .tracks
        .iter()
        .find(|t| t.id == Some(PersonId::Text("carol".into())))
        .expect("carol");
    let at = [c.points[5].xyz[0], c.points[5].xyz[1]];
    let (t, note) = choose(&people, &Choice::Auto, &[at], &dir).expect("auto");
    assert_eq!(t.id, Some(PersonId::Text("carol".into())), "{note}");
    let err = choose(&people, &Choice::Id("dave".into()), &[], &dir).expect_err("no dave");
    assert!(err.to_string().contains("alice, bob, carol"), "{err}");
}

/// Several positions per message without a person-id path is an error that
/// says what to pass; an index selects one.
#[test]
fn arrays_without_ids_need_an_id_path_or_an_index() {
    let all = expected();
    let e = &all["pose_array"];
    let dir = common::root().join("tests/fixtures/trackers/pose_array");
    let err = read_people(&dir, &opts(), &Source::Path(selector(e))).expect_err("3 per message");
    assert!(
        matches!(err, RecordingError::Person { .. }) && err.to_string().contains("--person-id"),
        "{err}"
    );
    let mut sel = selector(e);
    sel.worker = MessagePath::parse("/people/poses.poses[0].position").expect("index");
    let (people, _, _) =
        read_people(&dir, &opts(), &Source::Path(sel.clone())).expect("one per message");
    assert_eq!(people.tracks.len(), 1);
    let first = &e["messages"][0]["items"][0];
    assert_eq!(
        people.tracks[0].points[0].xyz[0],
        first[1].as_f64().expect("x")
    );
    // Empty arrays (messages 20, 21) are losses of the one track.
    assert_eq!(people.tracks[0].lost_ns.len(), 2);
}

/// Paths that do not fit the recording's types name what the type has.
#[test]
fn bad_paths_name_the_type_and_its_fields() {
    let dir = common::root().join("tests/fixtures/trackers/tracked_persons");
    let bad = |path: &str, id: Option<&str>| {
        let sel = Selector {
            worker: MessagePath::parse(path).expect("parses"),
            person_id: id.map(|p| (p.to_string(), parse_relative(p).expect("rel"))),
            person_id_divisor: None,
        };
        read_people(&dir, &opts(), &Source::Path(sel.clone()))
            .expect_err(path)
            .to_string()
    };
    let m = bad("/tracked_persons.tracks[:].pose.position", None);
    assert!(
        m.contains("geometry_msgs/PoseWithCovariance")
            && m.contains("try")
            && m.contains("tracked_persons"),
        "{m}"
    );
    let m = bad(
        "/tracked_persons.tracks[:].pose.pose.position",
        Some(".is_occluded"),
    );
    assert!(m.contains("not a person id"), "{m}");
    let m = bad("/nope.x", None);
    assert!(
        m.contains("no topic \"/nope\"") && m.contains("/tracked_persons"),
        "{m}"
    );
}

/// The whole process: `inspect --worker --person-id --person` reads the
/// worker track of a multi-person recording, says who it chose, and
/// `--schema` lists the paths to write.
#[test]
fn inspect_reads_a_multi_person_recording() {
    let dir = "tests/fixtures/trackers/people";
    let o = common::run(&[
        "inspect",
        dir,
        "--worker",
        "/people.people[:].position",
        "--person-id",
        ".name",
        "--person",
        "bob",
        "--json",
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("worker: person bob of 3"),
        "{out}\n{}",
        common::stderr(&o)
    );
    let v: Value = serde_json::from_str(&out).expect("json");
    let n = v[0]["worker_samples"].as_u64().expect("samples");
    assert_eq!(
        n, 23,
        "bob is missing from 5 messages and everyone from 2: {out}"
    );
    // bob's losses are tracking losses (a warning), not interpolated.
    assert!(out.contains("gap"), "{out}");
    let o = common::run(&["inspect", dir, "--schema", "/people"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("--worker /people.people[:].position   person id: .name"),
        "{out}"
    );
}

fn opts_with(cell_toml: &str) -> ReadOptions {
    let cell =
        coworker::io::cell_file::parse(cell_toml, std::path::Path::new("test.toml")).expect("cell");
    ReadOptions::from_cell(&cell)
}

/// ROS4HRI people as TF frames `body_<id>`: each frame's origin, chained
/// through `/tf_static` into the cell frame; with the cell frame `world`
/// (rotated 90 degrees about z and moved (1, 2, 0) from `cell`) every
/// position is that transform of the writer's.
#[test]
fn tf_people_are_chained_into_the_cell_frame() {
    let all = expected();
    let e = &all["hri_ids_tf"];
    let dir = common::root().join("tests/fixtures/trackers/hri_ids_tf");
    for (frame, map) in [
        (
            "cell",
            Box::new(|p: [f64; 3]| p) as Box<dyn Fn([f64; 3]) -> [f64; 3]>,
        ),
        (
            "world",
            Box::new(|p: [f64; 3]| [1.0 - p[1], 2.0 + p[0], p[2]]),
        ),
    ] {
        let o = opts_with(&format!(
            "[sensor]\nworker = \"tf:body_*\"\ncell_frame = \"{frame}\"\n"
        ));
        let source = o.worker.as_ref().expect("tf source").0.clone();
        let (people, _, _) = read_people(&dir, &o, &source).expect("reads");
        assert_eq!(people.tracks.len(), 3, "{frame}");
        let mut n = 0;
        for m in e["messages"].as_array().expect("messages") {
            let log = m["log_time_ns"].as_u64().expect("t");
            for it in m["items"].as_array().expect("items") {
                let id = PersonId::Text(it[0].as_str().expect("id").to_string());
                let want = map([1, 2, 3].map(|k| it[k].as_f64().expect("x")));
                let t = people
                    .tracks
                    .iter()
                    .find(|t| t.id.as_ref() == Some(&id))
                    .expect("person");
                // The TF message is logged 0.1 ms after the ids message.
                let p = t
                    .points
                    .iter()
                    .find(|p| p.log_ns.abs_diff(log) < 1_000_000)
                    .expect("point");
                for k in 0..3 {
                    assert!(
                        (p.xyz[k] - want[k]).abs() < 1e-12,
                        "{frame} {id}: {:?} vs {want:?}",
                        p.xyz
                    );
                }
                n += 1;
            }
        }
        assert!(n > 60, "{n}");
    }
    // A frame the recording does not connect: an error naming both frames
    // and the frames it has.
    let o = opts_with("[sensor]\nworker = \"/people.people[:].position\"\nperson_id = \".name\"\ncell_frame = \"world\"\n");
    let source = o.worker.as_ref().expect("path").0.clone();
    let err = read_people(
        &common::root().join("tests/fixtures/trackers/people"),
        &o,
        &source,
    )
    .expect_err("no tf");
    let m = err.to_string();
    assert!(
        m.contains("\"cell\"") && m.contains("\"world\"") && m.contains("(none)"),
        "{m}"
    );
}

/// `export`: one row per person and message with the writer's values, in
/// CSV and in Parquet (read back through the crate's reader); strings are
/// raw; a recording without the topic is a warning, not a failure.
#[test]
fn export_writes_every_value_raw_per_row() {
    let all = expected();
    let d = tempfile::tempdir().expect("tmp");
    let out = d.path().join("exp");
    let o = common::run(&[
        "export",
        "tests/fixtures/trackers/people",
        "tests/fixtures/trackers/joint_state",
        "--path",
        "/people.people[:].position",
        "--person-id",
        ".name",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(common::code(&o), 3, "{}", common::stderr(&o));
    assert!(common::stderr(&o).contains("no topic \"/people\""));
    let csv = std::fs::read_to_string(out.join("people/people_people_position.csv")).expect("csv");
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("log_time_ns,stamp_ns,person_id,x,y,z"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let mut want = Vec::new();
    for m in all["people"]["messages"].as_array().expect("messages") {
        for it in m["items"].as_array().expect("items") {
            want.push((
                m["log_time_ns"].as_u64().expect("t"),
                it[0].as_str().expect("id").to_string(),
                it[1].as_f64().expect("x"),
            ));
        }
    }
    assert_eq!(rows.len(), want.len());
    for (r, (t, id, x)) in rows.iter().zip(&want) {
        assert_eq!(r[0].parse::<u64>().expect("t"), *t);
        assert_eq!(r[2], id);
        assert_eq!(r[3].parse::<f64>().expect("x").to_bits(), x.to_bits());
    }
    let df = coworker::io::table::read_parquet(
        &out.join("people/people_people_position.parquet"),
        "coworker.export",
        1,
    )
    .expect("parquet");
    assert_eq!(df.height(), want.len());
    assert!(df.column("person_id").is_ok() && df.column("x").is_ok());
    // Strings: one row per element of a sequence.
    let o = common::run(&[
        "export",
        "tests/fixtures/trackers/joint_state",
        "--path",
        "/joint_states.name[:]",
        "--out",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(common::code(&o), 0, "{}", common::stderr(&o));
    let csv = std::fs::read_to_string(out.join("joint_state/joint_states_name.csv")).expect("csv");
    assert!(
        csv.lines().nth(1).expect("row").ends_with(",shoulder"),
        "{csv}"
    );
    assert_eq!(csv.lines().count(), 1 + 60);
}

/// `--start` / `--end`: seconds from the first message, or RFC 3339 times,
/// select the same messages.
#[test]
fn start_and_end_select_messages_by_time() {
    let rec = "datasets/paper-cell/B/trial_11";
    let count = |extra: &[&str]| {
        let mut args = vec!["inspect", "--json", rec];
        args.extend_from_slice(extra);
        let o = common::run(&args);
        assert!(matches!(common::code(&o), 0 | 3), "{}", common::stderr(&o));
        let v: Value = serde_json::from_slice(&o.stdout).expect("json");
        v[0]["topics"][0]["count"].as_u64().expect("count")
    };
    let all = count(&[]);
    let rel = count(&["--start", "5", "--end", "10"]);
    // The dataset's trial 11 of B starts at 2026-01-05T09:48:00Z.
    let abs = count(&[
        "--start",
        "2026-01-05T09:48:05Z",
        "--end",
        "2026-01-05T10:48:10+01:00",
    ]);
    assert!(rel > 100 && rel < all / 2, "{rel} of {all}");
    assert_eq!(rel, abs);
    let o = common::run(&["inspect", rec, "--end", "soon"]);
    assert_eq!(common::code(&o), 1);
    assert!(
        common::stderr(&o).contains("--end"),
        "{}",
        common::stderr(&o)
    );
}

/// The fixtures without positions: every JointState position and velocity,
/// and every hri IdsList id, exported and equal to the writer's.
#[test]
fn joint_states_and_id_lists_export_the_writers_values() {
    let all = expected();
    let d = tempfile::tempdir().expect("tmp");
    let out = d.path().to_str().expect("utf-8").to_string();
    for (dir, path, key) in [
        ("joint_state", "/joint_states.position[:]", "position"),
        ("joint_state", "/joint_states.velocity[:]", "velocity"),
        ("hri_ids_tf", "/humans/bodies/tracked.ids[:]", "ids"),
    ] {
        let o = common::run(&[
            "export",
            &format!("tests/fixtures/trackers/{dir}"),
            "--path",
            path,
            "--out",
            &out,
            "--force",
        ]);
        assert_eq!(common::code(&o), 0, "{}", common::stderr(&o));
        let file = std::path::Path::new(&out).join(dir).join(format!(
            "{}.csv",
            path.trim_start_matches('/')
                .replace(['/', '.'], "_")
                .replace("[:]", "")
        ));
        let csv =
            std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let got: Vec<(u64, String)> = csv
            .lines()
            .skip(1)
            .map(|l| {
                let c: Vec<&str> = l.split(',').collect();
                (c[0].parse().expect("log time"), c[2].to_string())
            })
            .collect();
        let e = &all[if dir == "joint_state" {
            "joint_state"
        } else {
            "hri_ids_tf"
        }];
        let mut want = Vec::new();
        for m in e["messages"].as_array().expect("messages") {
            for v in m[key].as_array().expect("values") {
                let t = m["log_time_ns"].as_u64().expect("t");
                want.push((
                    t,
                    v.as_str()
                        .map(String::from)
                        .unwrap_or_else(|| format!("{:?}", v.as_f64().expect("number"))),
                ));
            }
        }
        assert_eq!(got, want, "{dir} {path}");
    }
}
