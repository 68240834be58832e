//! Every input a fuzz target (fuzz/, scripts/fuzz.sh) crashed on, kept under
//! tests/fixtures/fuzz/TARGET/ and run through the same code as the target:
//! each must now give an error that names the file, or a sound result.

use coworker::cell::CellParams;
use coworker::io::recording::{inspect, read_worker, ReadOptions};
use coworker::io::{cdr, cell_file, manifest::Manifest, model_file::ModelFile, table};
use std::path::{Path, PathBuf};

fn inputs(target: &str) -> Vec<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/fuzz")
        .join(target);
    let mut v: Vec<PathBuf> = std::fs::read_dir(&d)
        .map(|r| r.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

fn name(p: &Path) -> &str {
    p.file_name().and_then(|n| n.to_str()).expect("name")
}

#[test]
fn recording_crashes_are_errors_naming_the_file() {
    let opts = ReadOptions::from_cell(&CellParams::default().check().expect("cell"));
    let found = inputs("recording");
    assert!(!found.is_empty());
    for p in found {
        match read_worker(&p, &opts) {
            Ok(w) => assert_eq!(w.messages, w.samples.len()),
            Err(e) => assert!(e.to_string().contains(name(&p)), "{e}"),
        }
        if let Err(e) = inspect(&p, &opts, 0.03, 5.0) {
            assert!(e.to_string().contains(name(&p)), "{e}");
        }
    }
}

#[test]
fn other_targets_crashes_are_errors() {
    for p in inputs("cdr") {
        let b = std::fs::read(&p).expect("read");
        let _ = cdr::decode_point_stamped(&b);
        let _ = cdr::decode_pose_stamped(&b);
        let _ = cdr::decode_joint_state(&b);
    }
    for p in inputs("model_file") {
        if let Err(e) = ModelFile::read(&p) {
            assert!(e.to_string().contains(name(&p)), "{e}");
        }
    }
    let parquet = inputs("parquet_table");
    assert!(!parquet.is_empty(), "the Parquet crashes are kept");
    for p in parquet {
        if let Err(e) = table::read_parquet(&p, "coworker.trajectory", 1) {
            assert!(e.to_string().contains(name(&p)), "{e}");
        }
    }
    for p in inputs("cell_file") {
        if let Err(e) = cell_file::load(&p) {
            assert!(e.to_string().contains(name(&p)), "{e}");
        }
    }
    for p in inputs("manifest") {
        if let Err(e) = Manifest::load(&p) {
            assert!(e.to_string().contains(name(&p)), "{e}");
        }
    }
}

/// Message paths the msg_path target found that did not print back to the
/// same path (a quoted topic printed unquoted), and hand-made relatives:
/// every path that parses prints to text that parses to the same path.
#[test]
fn message_paths_print_back_to_themselves() {
    use coworker::io::msg::path::MessagePath;
    let found = inputs("msg_path");
    assert!(!found.is_empty());
    let mut texts: Vec<String> = found
        .iter()
        .map(|p| {
            let b = std::fs::read(p).expect("read");
            let t = String::from_utf8_lossy(&b).into_owned();
            t.split('\n').next().unwrap_or("").to_string()
        })
        .collect();
    texts.extend(
        [
            "/\"a.b c\".x",
            "/people.people[:]{name==\"a}b\"}.position",
            "/p.q{s==\"x'\\\"y\"}.r",
            "/p.q[-2:]{n==1e300}.r",
        ]
        .map(String::from),
    );
    for t in texts {
        if let Ok(p) = MessagePath::parse(&t) {
            let again = MessagePath::parse(&p.to_string())
                .unwrap_or_else(|e| panic!("{t:?} printed as {p}: {e}"));
            assert_eq!(p, again, "{t:?}");
        }
    }
    for bad in ["/p{x==NaN}", "/p{x==inf}"] {
        let e = MessagePath::parse(bad).expect_err(bad);
        assert!(e.to_string().contains("finite"), "{e}");
    }
}

/// Inputs the ROS 1 bag and sqlite3 reader targets crashed on (a page size
/// of 0 divided by zero), through the same reads as the target: an error
/// naming the file, or a sound result.
#[test]
fn db3_and_bag_crashes_are_errors_naming_the_file() {
    let opts = ReadOptions::from_cell(&CellParams::default().check().expect("cell"));
    let d = tempfile::tempdir().expect("tmp");
    let mut n = 0;
    for (target, ext) in [("db3", "db3"), ("rosbag1", "bag")] {
        for src in inputs(target) {
            // The readers pick the format by extension, as the target did.
            let p = d.path().join(format!("{}.{ext}", name(&src)));
            std::fs::copy(&src, &p).expect("copy");
            match read_worker(&p, &opts) {
                Ok(w) => assert_eq!(w.messages, w.samples.len()),
                Err(e) => assert!(e.to_string().contains(name(&p)), "{e}"),
            }
            if let Err(e) = inspect(&p, &opts, 0.03, 5.0) {
                assert!(e.to_string().contains(name(&p)), "{e}");
            }
            n += 1;
        }
    }
    assert!(n >= 1);
}
