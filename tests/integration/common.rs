//! Shared by the integration tests: the schema of a versioned file (Parquet
//! columns and types, JSON key paths), compared against its golden under
//! `tests/fixtures/golden/` (see `tests/golden.rs`).

#![allow(dead_code)]

use polars::prelude::*;
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The golden directory.
pub fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/golden")
}

/// (column, dtype) of a Parquet file, and its coworker format and version.
pub fn parquet_schema(p: &Path) -> (Vec<(String, String)>, String, String) {
    let mut r = ParquetReader::new(std::fs::File::open(p).expect("open"));
    let md = r.get_metadata().expect("metadata").clone();
    let kv = |k: &str| {
        md.key_value_metadata()
            .as_ref()
            .and_then(|v| v.iter().find(|e| e.key == k))
            .and_then(|e| e.value.clone())
            .unwrap_or_default()
    };
    let (f, v) = (
        kv(coworker::io::table::KEY_FORMAT),
        kv(coworker::io::table::KEY_SCHEMA_VERSION),
    );
    let df = r.finish().expect("read");
    let cols = df
        .columns()
        .iter()
        .map(|c| (c.name().to_string(), c.dtype().to_string()))
        .collect();
    (cols, f, v)
}

/// Every key path of a JSON document (array elements merged as `[]`).
pub fn json_paths(v: &Value) -> BTreeSet<String> {
    fn walk(v: &Value, at: &str, out: &mut BTreeSet<String>) {
        match v {
            Value::Object(m) => {
                for (k, x) in m {
                    let p = format!("{at}.{k}");
                    out.insert(p.clone());
                    walk(x, &p, out);
                }
            }
            Value::Array(a) => {
                for x in a {
                    walk(x, &format!("{at}[]"), out);
                }
            }
            _ => {}
        }
    }
    let mut out = BTreeSet::new();
    walk(v, "", &mut out);
    out
}

/// Asserts that a file the current build wrote has its golden's schema:
/// same format and version and the same columns and types (Parquet) or key
/// paths (JSON). A schema change must bump the version and add a golden.
pub fn assert_schema_matches_golden(fresh: &Path, golden_name: &str) {
    let g = golden_dir().join(golden_name);
    let hint = "a schema changed without a version bump: bump schema_version and add a new golden beside the old one (tests/golden.rs)";
    if golden_name.ends_with(".parquet") {
        let (a, fa, va) = parquet_schema(&g);
        let (b, fb, vb) = parquet_schema(fresh);
        assert_eq!(
            (fa, va),
            (fb, vb),
            "{}: format/version vs {golden_name}",
            fresh.display()
        );
        assert_eq!(
            a,
            b,
            "{}: columns differ from {golden_name}; {hint}",
            fresh.display()
        );
    } else {
        let read = |p: &Path| -> Value {
            serde_json::from_str(&std::fs::read_to_string(p).expect("read")).expect("json")
        };
        let (a, b) = (read(&g), read(fresh));
        assert_eq!(
            (&a["format"], &a["schema_version"]),
            (&b["format"], &b["schema_version"]),
            "{}",
            fresh.display()
        );
        let (pa, pb) = (json_paths(&a), json_paths(&b));
        let missing: Vec<_> = pa.difference(&pb).collect();
        let added: Vec<_> = pb.difference(&pa).collect();
        assert!(
            missing.is_empty() && added.is_empty(),
            "{}: vs {golden_name}: missing {missing:?}, added {added:?}; {hint}",
            fresh.display()
        );
    }
}

/// The first file (in path order) under `dir` whose path ends with `suffix`.
pub fn find_first(dir: &Path, suffix: &str) -> PathBuf {
    let mut stack = vec![dir.to_owned()];
    let mut found = Vec::new();
    while let Some(p) = stack.pop() {
        for e in std::fs::read_dir(&p).expect("dir").flatten() {
            let q = e.path();
            if q.is_dir() {
                stack.push(q);
            } else if q.to_string_lossy().ends_with(suffix) {
                found.push(q);
            }
        }
    }
    found.sort();
    found
        .into_iter()
        .next()
        .unwrap_or_else(|| panic!("no {suffix} under {}", dir.display()))
}

/// Every golden whose file a run directory holds, checked against it.
pub fn assert_run_matches_goldens(out: &Path) {
    for (fresh, golden) in [
        (
            find_first(&out.join("predict"), ".trajectory.parquet"),
            "trajectory-v1.parquet",
        ),
        (
            find_first(&out.join("sim/B/test"), ".sim.parquet"),
            "sim-v1.parquet",
        ),
        (
            out.join("report/tables/waiting_time.parquet"),
            "report-waiting_time-v1.parquet",
        ),
        (out.join("models/B/model_trial_02.json"), "model-v6.json"),
        (
            out.join("models/B/learning_curve.json"),
            "learning-curve-v2.json",
        ),
        (
            find_first(&out.join("predict/B"), "metrics.json"),
            "predict-metrics-v2.json",
        ),
        (
            out.join("sim/B/test/simulate-summary.json"),
            "simulate-summary-v4.json",
        ),
        (out.join("run.json"), "run-v4.json"),
    ] {
        assert_schema_matches_golden(&fresh, golden);
    }
}

/// Loads the report page in headless Chromium (Debian's `chromium`, which
/// `.ci/run` installs) in a 1280x800 window: it must lay out every plot at a
/// visible size, show the verdict and at least one whole plot on the first
/// screen, be no wider than the window, and log no console error; a
/// screenshot of the first screen is taken and must be 1280x800. Skipped with a message where Chromium is absent, unless
/// COWORKER_REQUIRE_CHROMIUM is set (CI). Returns Chromium's log (None
/// when skipped).
pub fn chromium_renders(page: &Path) -> Option<String> {
    let bin = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .into_iter()
        .find(|p| Path::new(p).is_file());
    let Some(bin) = bin else {
        assert!(
            std::env::var_os("COWORKER_REQUIRE_CHROMIUM").is_none(),
            "COWORKER_REQUIRE_CHROMIUM is set but chromium is not installed"
        );
        eprintln!(
            "chromium not installed: skipping the headless render check of {}",
            page.display()
        );
        return None;
    };
    let profile = tempfile::tempdir().expect("profile dir");
    let url = format!(
        "file://{}",
        page.canonicalize().expect("page path").display()
    );
    let o = Command::new(bin)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--enable-logging=stderr",
            "--v=0",
            "--window-size=1280,800",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg(&url)
        .output()
        .expect("run chromium");
    let dom = String::from_utf8_lossy(&o.stdout);
    let log = String::from_utf8_lossy(&o.stderr);
    let figures = std::fs::read_to_string(page)
        .expect("page")
        .matches("<figure")
        .count();
    let want = format!("data-plots-rendered=\"{figures}/{figures}\"");
    assert!(
        figures >= 8 && dom.contains(&want),
        "chromium did not lay out every plot (want {want}); DOM head: {}",
        &dom[..dom.len().min(400)]
    );
    // The page's self-check: what the first screen holds, and no
    // horizontal scrolling.
    let first = dom
        .split("data-first-screen=\"")
        .nth(1)
        .and_then(|r| r.split('"').next())
        .expect("the page's first-screen check ran");
    let plots: usize = first
        .split(';')
        .find_map(|kv| kv.strip_prefix("plots="))
        .and_then(|v| v.parse().ok())
        .expect("plots on the first screen");
    assert!(
        first.starts_with("verdict=1;") && plots >= 1,
        "the first screen at 1280x800 must show the verdict and a plot: {first}"
    );
    assert!(
        dom.contains("data-overflow-x=\"0\""),
        "the page is wider than a 1280 px window"
    );
    let shot = profile.path().join("first-screen.png");
    let o2 = Command::new(bin)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--window-size=1280,800",
        ])
        .arg(format!(
            "--user-data-dir={}",
            profile.path().join("shot").display()
        ))
        .arg(format!("--screenshot={}", shot.display()))
        .arg(&url)
        .output()
        .expect("run chromium for the screenshot");
    let png = std::fs::read(&shot).unwrap_or_else(|e| {
        panic!(
            "no screenshot ({e}): {}",
            String::from_utf8_lossy(&o2.stderr)
        )
    });
    // PNG signature, then IHDR: width and height as big-endian u32.
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let dim = |at: usize| u32::from_be_bytes([png[at], png[at + 1], png[at + 2], png[at + 3]]);
    assert_eq!((dim(16), dim(20)), (1280, 800), "screenshot size");
    let errors: Vec<&str> = log
        .lines()
        .filter(|l| {
            (l.contains("CONSOLE") && !l.contains(":INFO:CONSOLE")) || l.contains("Uncaught")
        })
        .collect();
    assert!(errors.is_empty(), "console errors: {errors:?}");
    Some(log.into_owned())
}

/// The binary under test.
pub const BIN: &str = env!("CARGO_BIN_EXE_coworker");

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Runs the binary from the repository root.
pub fn run(args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .args(args)
        .current_dir(root())
        .output()
        .expect("spawn coworker")
}

/// The exit code.
pub fn code(o: &std::process::Output) -> i32 {
    o.status.code().expect("exit code")
}

/// Standard error as text.
pub fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `dir/tiny`: a dataset generated from the paper cell with one participant
/// (A), `regular` regular and `irregular` irregular trials.
pub fn synth_tiny(dir: &Path, seed: u64, regular: u32, irregular: u32) -> PathBuf {
    let data = dir.join("tiny");
    let (seed, regular, irregular) = (seed.to_string(), regular.to_string(), irregular.to_string());
    let o = run(&[
        "synth",
        "--cell",
        "datasets/paper-cell/cell.toml",
        "--out",
        data.to_str().expect("utf-8"),
        "--seed",
        &seed,
        "--participants",
        "1",
        "--regular",
        &regular,
        "--irregular",
        &irregular,
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    data
}

/// Every file under `dir` (relative, in path order) with its bytes,
/// leaving out what names a process or the order things finished in: the
/// logs (`run.log`, `logs/`) and lock files.
pub fn run_files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    fn walk(base: &Path, dir: &Path, out: &mut Vec<(PathBuf, Vec<u8>)>) {
        let mut e: Vec<_> = std::fs::read_dir(dir)
            .expect("dir")
            .map(|e| e.expect("entry").path())
            .collect();
        e.sort();
        for p in e {
            let name = p.file_name().expect("name").to_string_lossy().into_owned();
            if p.is_dir() {
                if name != "logs" {
                    walk(base, &p, out);
                }
            } else if name != "run.log" && !name.ends_with(".lock") {
                let rel = p.strip_prefix(base).expect("inside").to_path_buf();
                out.push((rel, std::fs::read(&p).expect("read")));
            }
        }
    }
    let mut v = Vec::new();
    walk(dir, dir, &mut v);
    v
}
