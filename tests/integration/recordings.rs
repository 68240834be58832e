//! Reading recordings through the library: truncation salvage, corruption,
//! data-quality findings, wrong inputs, CSV import of real walking (CITR).

use coworker::cell::CellParams;
use coworker::io::recording::{inspect, read_worker, ReadOptions};
use coworker::io::{cdr, rosbag2, RecordingError};
use coworker::track::IssueKind;
use std::path::{Path, PathBuf};

fn opts() -> ReadOptions {
    ReadOptions::from_cell(&CellParams::default().check().expect("cell"))
}

fn point(ns: u64, x: f64, y: f64) -> Vec<u8> {
    let (sec, nanosec) = cdr::ns_to_time(ns as i64);
    cdr::encode_point_stamped(&cdr::PointStamped {
        header: cdr::Header {
            sec,
            nanosec,
            frame_id: "cell".into(),
        },
        point: [x, y, 0.0],
    })
}

fn worker_topic() -> rosbag2::TopicSpec {
    rosbag2::TopicSpec {
        name: "/worker/position".into(),
        type_name: "geometry_msgs/msg/PointStamped".into(),
        definition: cdr::schema::POINT_STAMPED.into(),
    }
}

/// A bag of `n` samples every 30 ms; `tweak` may edit (time, x) pairs.
fn bag(dir: &Path, n: usize, tweak: impl Fn(usize, &mut u64, &mut f64)) -> PathBuf {
    let p = dir.join("bag");
    let msgs: Vec<(usize, u64, Vec<u8>)> = (0..n)
        .map(|i| {
            let mut t = 1_000_000_000_000 + i as u64 * 30_000_000;
            let mut x = i as f64 * 0.01;
            tweak(i, &mut t, &mut x);
            (0, t, point(t, x, 1.0))
        })
        .collect();
    rosbag2::write_bag(&p, &[worker_topic()], &msgs).expect("write bag");
    p
}

fn truncate_copies(src: &Path, step: usize) -> Vec<(usize, Result<usize, String>)> {
    let bytes = std::fs::read(src).expect("read");
    let d = tempfile::tempdir().expect("tmp");
    let mut out = Vec::new();
    for cut in (0..bytes.len()).step_by(step) {
        let p = d.path().join("cut.mcap");
        std::fs::write(&p, &bytes[..cut]).expect("write");
        let r = read_worker(&p, &opts()).map(|w| {
            if cut < bytes.len() {
                assert!(
                    w.issues.iter().any(|i| i.kind == IssueKind::Truncated),
                    "cut {cut}: no truncation finding"
                );
            }
            w.samples.len()
        });
        out.push((cut, r.map_err(|e| e.to_string())));
    }
    out
}

#[test]
fn truncated_recordings_keep_every_complete_message() {
    let d = tempfile::tempdir().expect("tmp");
    let b = bag(d.path(), 400, |_, _, _| {});
    let file = b.join("bag_0.mcap");
    let full = read_worker(&file, &opts()).expect("full").samples;
    assert_eq!(full.len(), 400);
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/interop/mcap_ros2_none.mcap");
    for src in [file, fixture] {
        let total = read_worker(&src, &opts()).expect("full").samples.len();
        let mut last = 0usize;
        let results = truncate_copies(&src, 29);
        let mut salvaged = 0;
        for (cut, r) in results {
            match r {
                Ok(n) => {
                    assert!(n >= last, "{}: cut {cut}: {n} < {last}", src.display());
                    assert!(n <= total);
                    last = n;
                    salvaged += 1;
                }
                Err(m) => {
                    // Only a cut inside the magic/header may fail, and it names the file.
                    assert!(
                        cut < 64 || m.contains("no topic"),
                        "{}: cut {cut}: {m}",
                        src.display()
                    );
                    assert!(m.contains("cut.mcap"), "{m}");
                }
            }
        }
        assert!(salvaged > 10);
        // Cutting inside the summary section keeps every message.
        assert_eq!(last, total, "{}", src.display());
    }
}

#[test]
fn bit_flips_never_panic_and_errors_name_the_file() {
    let d = tempfile::tempdir().expect("tmp");
    let b = bag(d.path(), 300, |_, _, _| {});
    let bytes = std::fs::read(b.join("bag_0.mcap")).expect("read");
    let p = d.path().join("flipped.mcap");
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    for _ in 0..300 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let mut c = bytes.clone();
        let pos = (state % c.len() as u64) as usize;
        c[pos] ^= 1 << (state >> 61);
        std::fs::write(&p, &c).expect("write");
        if let Err(e) = read_worker(&p, &opts()) {
            assert!(e.to_string().contains("flipped.mcap"), "{e}");
        }
    }
}

#[test]
fn nan_duplicates_backwards_and_gaps_are_reported() {
    let d = tempfile::tempdir().expect("tmp");
    let b = bag(d.path(), 200, |i, t, x| {
        if i == 10 {
            *x = f64::NAN;
        }
        if i == 20 {
            *t -= 30_000_000; // duplicate of 19
        }
        if i == 30 {
            *t -= 90_000_000; // goes back
        }
        if i >= 100 {
            *t += 2_000_000_000; // a 2 s gap
        }
    });
    let info = inspect(&b, &opts(), 0.03, 5.0).expect("inspect");
    assert!(info.has_warnings());
    let kinds: Vec<IssueKind> = info.issues.iter().map(|i| i.kind).collect();
    for k in [
        IssueKind::NonFinite,
        IssueKind::DuplicateStamp,
        IssueKind::NonMonotonic,
        IssueKind::Gap,
    ] {
        assert!(kinds.contains(&k), "{k:?} missing from {kinds:?}");
    }
    let w = read_worker(&b, &opts()).expect("read");
    let (r, _) = coworker::track::prepare(&w.samples, 0.03, 5.0);
    assert_eq!(r.segments.len(), 2, "the gap splits the track");
    assert!(r
        .segments
        .iter()
        .all(|s| s.points.iter().all(|p| p[0].is_finite())));
}

#[test]
fn wrong_inputs_are_clear_errors() {
    let d = tempfile::tempdir().expect("tmp");
    let not = d.path().join("notes.mcap");
    std::fs::write(&not, b"hello, this is not an mcap file at all").expect("write");
    let e = read_worker(&not, &opts()).expect_err("not mcap");
    assert!(matches!(e, RecordingError::NotMcap { .. }), "{e}");
    assert!(e.to_string().contains("notes.mcap"));
    let empty = d.path().join("empty.mcap");
    std::fs::write(&empty, b"").expect("write");
    assert!(matches!(
        read_worker(&empty, &opts()),
        Err(RecordingError::Empty { .. })
    ));
    let b = bag(d.path(), 5, |_, _, _| {});
    let mut o = opts();
    o.worker_topic = "/tracker/person".into();
    let e = read_worker(&b, &o).expect_err("missing topic");
    let m = e.to_string();
    assert!(
        m.contains("/tracker/person") && m.contains("/worker/position"),
        "{m}"
    );
    // A manifest given where a recording is expected.
    let man = d.path().join("manifest.toml");
    std::fs::write(&man, "format = \"coworker.manifest\"\n").expect("write");
    assert!(matches!(
        read_worker(&man, &opts()),
        Err(RecordingError::NotMcap { .. })
    ));
    // sqlite3 storage whose data file is missing: named.
    let sq = d.path().join("sqlite_bag");
    std::fs::create_dir(&sq).expect("mkdir");
    std::fs::write(
        sq.join("metadata.yaml"),
        "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: sqlite3\n  relative_file_paths: [a.db3]\n",
    )
    .expect("write");
    let e = read_worker(&sq, &opts()).expect_err("sqlite");
    assert!(e.to_string().contains("a.db3"), "{e}");
    // A storage plugin coworker does not read.
    std::fs::write(
        sq.join("metadata.yaml"),
        "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: ros1_bag\n  relative_file_paths: [a.bag]\n",
    )
    .expect("write");
    let e = read_worker(&sq, &opts()).expect_err("plugin");
    assert!(
        e.to_string().contains("ros1_bag") && e.to_string().contains("metadata.yaml"),
        "{e}"
    );
}

#[test]
fn bag_without_metadata_is_read_with_a_warning() {
    let d = tempfile::tempdir().expect("tmp");
    let b = bag(d.path(), 50, |_, _, _| {});
    std::fs::remove_file(b.join("metadata.yaml")).expect("rm");
    let w = read_worker(&b, &opts()).expect("reads");
    assert_eq!(w.samples.len(), 50);
    assert!(w
        .issues
        .iter()
        .any(|i| i.message.contains("no metadata.yaml")));
}

#[test]
fn citr_csv_imports_and_resamples() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/citr-p2p-uni");
    if !root.is_dir() {
        eprintln!("skipping: {} is absent", root.display());
        return;
    }
    let mut n = 0;
    for clip in 1..=4 {
        for person in 1..=8 {
            let p = root.join(format!("unidirection_no_vehicle_{clip:02}/p{person}.csv"));
            if !p.is_file() {
                continue;
            }
            let w = read_worker(&p, &opts()).unwrap_or_else(|e| panic!("{e}"));
            let (r, issues) = coworker::track::prepare(&w.samples, 0.03, 5.0);
            assert!(
                issues.iter().any(|i| i.kind == IssueKind::Resampled),
                "{}: 29.97 fps resampled",
                p.display()
            );
            let pts: Vec<[f64; 2]> = r.segments.iter().flat_map(|s| s.points.clone()).collect();
            assert!(pts.len() > 100);
            // Walking speeds of people: a median between 0.5 and 2.5 m/s.
            let mut v: Vec<f64> = pts
                .windows(2)
                .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) / 0.03)
                .collect();
            v.sort_by(f64::total_cmp);
            let med = v[v.len() / 2];
            assert!(
                med > 0.5 && med < 2.5,
                "{}: median speed {med}",
                p.display()
            );
            n += 1;
        }
    }
    assert!(n >= 20, "read {n} CITR tracks");
}

/// A plain MCAP file with one topic: `profile`, schema `(name, text)`,
/// message encoding `enc`, the given payloads every 30 ms.
fn mcap_file(
    path: &Path,
    profile: &str,
    schema: (&str, &str),
    enc: &str,
    payloads: &[Vec<u8>],
) -> PathBuf {
    let f = std::fs::File::create(path).expect("create");
    let mut w = mcap::WriteOptions::new()
        .profile(profile)
        .create(std::io::BufWriter::new(f))
        .expect("writer");
    let sid = w
        .add_schema(schema.0, "ros2msg", schema.1.as_bytes())
        .expect("schema");
    let cid = w
        .add_channel(sid, "/worker/position", enc, &Default::default())
        .expect("channel");
    for (i, p) in payloads.iter().enumerate() {
        let t = 1_000_000_000 + i as u64 * 30_000_000;
        let h = mcap::records::MessageHeader {
            channel_id: cid,
            sequence: i as u32,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&h, p).expect("message");
    }
    w.finish().expect("finish");
    path.to_owned()
}

#[test]
fn wrong_profile_type_schema_and_encoding_are_clear_errors() {
    let d = tempfile::tempdir().expect("tmp");
    let ps = "geometry_msgs/msg/PointStamped";
    let good: Vec<Vec<u8>> = (0..20)
        .map(|i| point(1_000_000_000 + i * 30_000_000, 0.1, 0.2))
        .collect();
    let check = |p: &Path, want: &[&str]| {
        let e = read_worker(p, &opts()).expect_err("must fail").to_string();
        let name = p.file_name().and_then(|n| n.to_str()).expect("name");
        assert!(e.contains(name), "{e}");
        for w in want {
            assert!(e.contains(w), "{w:?} not in {e}");
        }
        // inspect refuses the same input with the same message.
        let i = inspect(p, &opts(), 0.03, 5.0).expect_err("inspect must fail");
        assert_eq!(i.to_string(), e);
    };
    // The control: the same writer with the right settings reads.
    let ok = mcap_file(
        &d.path().join("ok.mcap"),
        "ros2",
        (ps, cdr::schema::POINT_STAMPED),
        "cdr",
        &good,
    );
    assert_eq!(read_worker(&ok, &opts()).expect("reads").samples.len(), 20);
    // Another profile (ROS 1).
    let p = mcap_file(
        &d.path().join("ros1.mcap"),
        "ros1",
        (ps, cdr::schema::POINT_STAMPED),
        "cdr",
        &good,
    );
    check(&p, &["profile", "\"ros1\""]);
    // A topic of the wrong type.
    let p = mcap_file(
        &d.path().join("twist.mcap"),
        "ros2",
        (
            "geometry_msgs/msg/TwistStamped",
            "std_msgs/Header header\ngeometry_msgs/Twist twist\n",
        ),
        "cdr",
        &good,
    );
    check(&p, &["TwistStamped", "/worker/position", "PointStamped"]);
    // A schema whose definition does not match its name.
    let p = mcap_file(
        &d.path().join("mismatch.mcap"),
        "ros2",
        (
            ps,
            "# a point\nstd_msgs/Header header\ngeometry_msgs/Vector3 vector\n",
        ),
        "cdr",
        &good,
    );
    check(
        &p,
        &[
            "declares type",
            "Vector3 vector",
            "expected [Header header; Point point]",
        ],
    );
    // JSON messages under the right type name.
    let p = mcap_file(
        &d.path().join("json.mcap"),
        "ros2",
        (ps, cdr::schema::POINT_STAMPED),
        "json",
        &good,
    );
    check(&p, &["encoding \"json\""]);
    // XCDR2 payloads (encapsulation 0x0007, little-endian delimited CDR2).
    let xcdr2: Vec<Vec<u8>> = good
        .iter()
        .map(|g| {
            let mut b = g.clone();
            b[1] = 0x07;
            b
        })
        .collect();
    let p = mcap_file(
        &d.path().join("xcdr2.mcap"),
        "ros2",
        (ps, cdr::schema::POINT_STAMPED),
        "cdr",
        &xcdr2,
    );
    check(&p, &["XCDR2", "message 0"]);
    // An empty recording: a valid MCAP file with no messages.
    let p = mcap_file(
        &d.path().join("nomsgs.mcap"),
        "ros2",
        (ps, cdr::schema::POINT_STAMPED),
        "cdr",
        &[],
    );
    let e = read_worker(&p, &opts())
        .expect_err("no messages")
        .to_string();
    assert!(
        e.contains("nomsgs.mcap") && e.contains("/worker/position"),
        "{e}"
    );
    // A model snapshot (JSON) given where a recording is expected.
    let m = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/model-v1.json");
    let e = read_worker(&m, &opts()).expect_err("model");
    assert!(matches!(e, RecordingError::NotMcap { .. }), "{e}");
    assert!(e.to_string().contains("model-v1.json"), "{e}");
}

/// Allocations per message of a read, from two lengths of the same
/// recording (what does not grow with the messages cancels).
fn allocations_per_message(read: impl Fn(&Path) -> usize) -> f64 {
    let d = tempfile::tempdir().expect("tmp");
    let mut counts = Vec::new();
    for n in [500usize, 5000] {
        let b = bag(&d.path().join(n.to_string()), n, |_, _, _| {});
        let file = b.join("bag_0.mcap");
        let before = super::alloc_count::this_thread();
        assert_eq!(read(&file), n);
        counts.push(super::alloc_count::this_thread() - before);
    }
    (counts[1] as f64 - counts[0] as f64) / 4500.0
}

/// Neither the hand-written PointStamped path nor the schema-driven
/// decoder (a Foxglove message path on the same topic) allocates per
/// message: the decoded tree, its strings and the item list are reused.
/// (Before the reuse the schema-driven path made 8 per message.)
#[test]
fn the_read_paths_allocate_nothing_per_message() {
    use coworker::io::msg::{path::MessagePath, Selector};
    use coworker::io::people::Source;
    let point = allocations_per_message(|f| read_worker(f, &opts()).expect("read").samples.len());
    let sel = Selector {
        worker: MessagePath::parse("/worker/position.point").expect("path"),
        person_id: None,
        person_id_divisor: None,
    };
    let dynamic = allocations_per_message(|f| {
        let (people, issues, _) =
            coworker::io::recording::read_people(f, &opts(), &Source::Path(sel.clone()))
                .expect("read");
        assert!(issues.is_empty(), "{issues:?}");
        people.tracks[0].points.len()
    });
    eprintln!("allocations per message: point {point}, schema-driven {dynamic}");
    assert!(point < 0.05, "point path: {point} allocations per message");
    assert!(
        dynamic < 0.05,
        "schema-driven path: {dynamic} allocations per message"
    );
}

/// The TF decoder decodes a steady stream of transforms (the shipped
/// recorded cell's /tf, four frames at 125 Hz) without allocating: each
/// message goes into the tree and the items of the one before.
#[test]
fn tf_messages_decode_without_allocating() {
    use coworker::io::msg::decode::Wire;
    use coworker::io::tf::TfDecoder;
    let file = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("datasets/recorded-cell/A/trial_10.record/trial_10.record_0.mcap");
    let mut payloads: Vec<Vec<u8>> = Vec::new();
    let mut schema = None;
    coworker::io::recording::for_each_topic_message(&file, 1 << 30, |ch, _, data| {
        if ch.topic == "/tf" {
            schema.get_or_insert_with(|| (ch.schema_name.clone(), ch.schema_text.clone()));
            payloads.push(data.to_vec());
        }
        Ok(())
    })
    .expect("read");
    let (name, text) = schema.expect("a /tf channel");
    assert!(payloads.len() > 1000, "{} /tf messages", payloads.len());
    let mut d = TfDecoder::new(&name, &text, Wire::Cdr).expect("decoder");
    let first = d.decode(&payloads[0]).expect("decodes").to_vec();
    assert!(!first.is_empty() && !first[0].child.is_empty(), "{first:?}");
    let before = super::alloc_count::this_thread();
    let mut transforms = 0;
    for p in &payloads[1..] {
        let items = d.decode(p).expect("decodes");
        transforms += items.len();
        assert!(items.iter().all(|it| it.tf.t.iter().all(|v| v.is_finite())));
    }
    let per = (super::alloc_count::this_thread() - before) as f64 / (payloads.len() - 1) as f64;
    assert!(transforms >= payloads.len() - 1);
    assert!(per < 0.01, "{per} allocations per /tf message");
}
