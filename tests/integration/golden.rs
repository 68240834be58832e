//! One golden file per schema version under `tests/fixtures/golden/`, and
//! what must hold of each: it keeps loading through the reader coworker uses,
//! with its format and version, and every value survives exactly.
//!
//! The goldens are frozen: a change to a schema bumps its version and adds a
//! new golden beside the old one, which must go on loading (through a
//! migration once one exists). `tests/cli.rs` checks that what the current
//! build writes still has each golden's columns and keys, so a schema change
//! without a version bump fails there.
//!
//! Add the goldens of a new schema version (existing goldens are never
//! rewritten): `cargo test --release --test golden -- --ignored regenerate`.

use coworker::cell::CellParams;
use coworker::io::cell_file;
use coworker::io::manifest::Manifest;
use coworker::io::model_file::ModelFile;
use coworker::io::table::read_parquet;
use polars::prelude::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common;

const BIN: &str = env!("CARGO_BIN_EXE_coworker");

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

use common::golden_dir as golden;

/// (golden file, format) for every Parquet schema.
pub const PARQUET: &[(&str, &str)] = &[
    ("trajectory-v1.parquet", "coworker.trajectory"),
    ("sim-v1.parquet", "coworker.sim"),
    ("plan-v1.parquet", "coworker.plan"),
    ("plan-solves-v1.parquet", "coworker.plan-solves"),
    (
        "report-waiting_time-v1.parquet",
        "coworker.report.waiting_time",
    ),
];

/// (golden file, format, version) for every JSON schema version.
pub const JSON: &[(&str, &str, u64)] = &[
    ("model-v1.json", "coworker.model", 1),
    ("model-v2.json", "coworker.model", 2),
    ("model-v3.json", "coworker.model", 3),
    ("model-v4.json", "coworker.model", 4),
    ("model-v5.json", "coworker.model", 5),
    ("model-v5-robust.json", "coworker.model", 5),
    ("model-v6.json", "coworker.model", 6),
    ("model-v6-robust.json", "coworker.model", 6),
    ("learning-curve-v1.json", "coworker.learning-curve", 1),
    ("learning-curve-v2.json", "coworker.learning-curve", 2),
    ("predict-metrics-v1.json", "coworker.predict-metrics", 1),
    ("predict-metrics-v2.json", "coworker.predict-metrics", 2),
    ("simulate-summary-v1.json", "coworker.simulate-summary", 1),
    ("simulate-summary-v2.json", "coworker.simulate-summary", 2),
    ("simulate-summary-v3.json", "coworker.simulate-summary", 3),
    ("simulate-summary-v4.json", "coworker.simulate-summary", 4),
    ("plan-summary-v1.json", "coworker.plan-summary", 1),
    ("run-v1.json", "coworker.run", 1),
    ("run-v2.json", "coworker.run", 2),
    ("run-v3.json", "coworker.run", 3),
    ("run-v4.json", "coworker.run", 4),
];

#[test]
fn every_parquet_golden_keeps_loading_with_its_schema() {
    for (file, format) in PARQUET {
        let p = golden().join(file);
        let df = read_parquet(&p, format, 1).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            df.height() > 0 && df.width() > 2,
            "{file}: {:?}",
            df.shape()
        );
        // Another format is refused by name.
        let e = read_parquet(&p, "coworker.other", 1).expect_err("wrong format");
        assert!(
            e.to_string().contains(file) && e.to_string().contains(format),
            "{e}"
        );
        // Every float column is finite or null (NaN is never written for "none").
        for c in df.columns() {
            if let Ok(f) = c.f64() {
                assert!(
                    f.iter().flatten().all(f64::is_finite),
                    "{file}: column {} has a non-finite value",
                    c.name()
                );
            }
        }
    }
}

#[test]
fn every_json_golden_keeps_loading_with_its_format_and_version() {
    for (file, format, version) in JSON {
        let p = golden().join(file);
        let v: Value = serde_json::from_str(&std::fs::read_to_string(&p).expect("read"))
            .unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(v["format"], *format, "{file}");
        assert_eq!(v["schema_version"], *version, "{file}");
        assert!(
            v["written_by"]
                .as_str()
                .is_some_and(|w| w.starts_with("coworker ")),
            "{file}"
        );
    }
    // Both model goldens load through the model reader and round-trip
    // exactly; v1 migrates (no calibration), v2 carries its calibration.
    for (file, calibrated) in [
        ("model-v1.json", false),
        ("model-v2.json", true),
        ("model-v3.json", true),
        ("model-v4.json", true),
        ("model-v5.json", true),
        ("model-v5-robust.json", true),
        ("model-v6.json", true),
        ("model-v6-robust.json", true),
    ] {
        let p = golden().join(file);
        let m = ModelFile::read(&p).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m.calibration.is_some(), calibrated, "{file}");
        // Region radii from v4 on; older calibrations load without them.
        if let Some(c) = &m.calibration {
            assert_eq!(c.regions.is_empty(), file < "model-v4.json", "{file}");
        }
        // v5 adds the learner; older files were learned by Alg. 2. The
        // robust goldens were learned by the robust learner (the default of
        // `learn` from v6 on) and carry its state.
        let robust = m.learn.learner == coworker::predict::model::Learner::Robust;
        assert_eq!(robust, file.ends_with("-robust.json"), "{file}");
        // v6 adds the input smoothing window; older files load with 1.
        assert_eq!(m.gmr.smoothing, 1, "{file}");
        assert_eq!(m.predictor.input_smoothing_steps, 1, "{file}");
        assert_eq!(m.gmr.smoothing_residual_m2, 0.0, "{file}");
        assert_eq!(m.robust_state.is_some(), robust, "{file}");
        let text = serde_json::to_string_pretty(&m).expect("ser");
        assert_eq!(ModelFile::parse(&text, &p).expect("again"), m);
        let cell = CellParams::default().check().expect("cell");
        m.predictor(&cell, &p).expect("predictor");
    }
}

#[test]
fn manifest_and_cell_goldens_keep_loading() {
    let (m, _) = Manifest::load(&golden().join("manifest-v1.toml")).expect("manifest golden");
    assert_eq!(m.schema_version, 1);
    assert_eq!(m.trials.len(), 3);
    assert!(m.trials.iter().all(|t| !t.segments.is_empty()));
    // The cell file is hand-written configuration without a schema version:
    // the golden is a frozen copy that must keep parsing to the same cell.
    let c = cell_file::load(&golden().join("cell-v0.toml")).expect("cell golden");
    let shipped = cell_file::load(&root().join("datasets/paper-cell/cell.toml")).expect("cell");
    assert_eq!(c.positions().len(), shipped.positions().len());
}

#[test]
fn wrong_kind_too_new_and_too_old_are_clear_errors() {
    let d = tempfile::tempdir().expect("tmp");
    let model = std::fs::read_to_string(golden().join("model-v1.json")).expect("read");
    let v: Value = serde_json::from_str(&model).expect("json");
    for (version, want) in [
        (
            Value::from(coworker::io::model_file::SCHEMA_VERSION + 1),
            "newer than this coworker reads",
        ),
        (Value::from(0), "predates schema 1"),
        (Value::Null, "predates schema 1"),
    ] {
        let mut w = v.clone();
        w["schema_version"] = version;
        let p = d.path().join("m.json");
        std::fs::write(&p, serde_json::to_string(&w).expect("ser")).expect("write");
        let e = ModelFile::read(&p).expect_err("refused").to_string();
        assert!(e.contains("m.json") && e.contains(want), "{e}");
    }
    // A run manifest given as a model.
    let e = ModelFile::read(&golden().join("run-v1.json")).expect_err("kind");
    assert!(e.to_string().contains("coworker.run"), "{e}");
    // A Parquet table without coworker's metadata.
    let p = d.path().join("plain.parquet");
    let mut df = df!("a" => [1.0f64, 2.0]).expect("df");
    ParquetWriter::new(std::fs::File::create(&p).expect("create"))
        .finish(&mut df)
        .expect("write");
    let e = read_parquet(&p, "", 1).expect_err("no version").to_string();
    assert!(
        e.contains("plain.parquet") && e.contains("missing or 0"),
        "{e}"
    );
}

/// First `n` rows of a table, with its coworker metadata, through the
/// writer coworker uses.
fn trim_parquet(src: &Path, dst: &Path, format: &str, n: usize) {
    if dst.exists() {
        return; // frozen
    }
    let df = read_parquet(src, format, 1).unwrap_or_else(|e| panic!("{e}"));
    let file = std::fs::File::open(src).expect("open");
    let mut r = ParquetReader::new(file);
    let md = r.get_metadata().expect("metadata");
    let prov = md
        .key_value_metadata()
        .as_ref()
        .and_then(|v| {
            v.iter()
                .find(|k| k.key == coworker::io::table::KEY_PROVENANCE)
        })
        .and_then(|k| k.value.clone())
        .unwrap_or_default();
    let df = df.head(Some(n));
    coworker::io::table::write_parquet(dst, df.into_columns(), format, 1, &prov)
        .expect("write golden");
}

fn run(args: &[&str]) {
    let o = Command::new(BIN).args(args).output().expect("run");
    assert!(
        matches!(o.status.code(), Some(0 | 3)),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
#[ignore = "writes tests/fixtures/golden; run only when adding a schema version"]
fn regenerate() {
    let d = tempfile::tempdir().expect("tmp");
    let out = d.path().join("run");
    let o = out.to_str().expect("utf8");
    let ds = root().join("datasets/paper-cell");
    let dss = ds.to_str().expect("utf8");
    run(&["run", dss, "--out", o]);
    let plan = d.path().join("plan");
    run(&[
        "plan",
        "--model",
        &format!("{o}/models/B/model_trial_09.json"),
        "--dataset",
        dss,
        "--trials",
        "11",
        "--out",
        plan.to_str().expect("utf8"),
    ]);
    let g = golden();
    std::fs::create_dir_all(&g).expect("mkdir");
    let find = |dir: &Path, suffix: &str| common::find_first(dir, suffix);
    trim_parquet(
        &find(&out.join("predict"), ".trajectory.parquet"),
        &g.join("trajectory-v1.parquet"),
        "coworker.trajectory",
        300,
    );
    trim_parquet(
        &find(&out.join("sim/B/test"), ".sim.parquet"),
        &g.join("sim-v1.parquet"),
        "coworker.sim",
        200,
    );
    trim_parquet(
        &find(&plan, ".plan.parquet"),
        &g.join("plan-v1.parquet"),
        "coworker.plan",
        200,
    );
    trim_parquet(
        &find(&plan, ".solves.parquet"),
        &g.join("plan-solves-v1.parquet"),
        "coworker.plan-solves",
        200,
    );
    trim_parquet(
        &out.join("report/tables/waiting_time.parquet"),
        &g.join("report-waiting_time-v1.parquet"),
        "coworker.report.waiting_time",
        40,
    );
    let copy = |src: PathBuf, name: &str| {
        if g.join(name).exists() {
            return; // frozen
        }
        std::fs::copy(&src, g.join(name)).unwrap_or_else(|e| panic!("{}: {e}", src.display()));
    };
    // model-v1.json to model-v5*.json are frozen; the current one is v6,
    // by Alg. 2 as the main job learns, and by the robust learner, the
    // default of `learn` (its state in the file).
    copy(out.join("models/B/model_trial_02.json"), "model-v6.json");
    let robust = d.path().join("robust");
    run(&[
        "learn",
        dss,
        "--participant",
        "B",
        "--trials",
        "1-3",
        "--out",
        robust.to_str().expect("utf8"),
    ]);
    copy(robust.join("B/model_trial_03.json"), "model-v6-robust.json");
    // learning-curve-v1.json is frozen (before the learner); the current one is v2.
    copy(
        out.join("models/B/learning_curve.json"),
        "learning-curve-v2.json",
    );
    // predict-metrics-v1.json is frozen (before the fair baselines); the current one is v2.
    copy(
        find(&out.join("predict/B"), "metrics.json"),
        "predict-metrics-v2.json",
    );
    // simulate-summary-v1.json to -v3.json are frozen; the current one is v4.
    copy(
        out.join("sim/B/test/simulate-summary.json"),
        "simulate-summary-v4.json",
    );
    copy(find(&plan, "plan-summary.json"), "plan-summary-v1.json");
    // run-v1.json to -v3.json are frozen; the current one is v4.
    copy(out.join("run.json"), "run-v4.json");
    copy(ds.join("cell.toml"), "cell-v0.toml");
    // The manifest: the shipped one cut to B's first three trials.
    let text = std::fs::read_to_string(ds.join("manifest.toml")).expect("manifest");
    let (mut m, _) = Manifest::load(&ds.join("manifest.toml")).expect("manifest");
    m.trials.retain(|t| t.participant == "B" && t.index <= 3);
    assert!(text.contains("coworker.manifest"));
    if !g.join("manifest-v1.toml").exists() {
        std::fs::write(g.join("manifest-v1.toml"), m.to_toml()).expect("write");
    }
}

#[test]
fn inconsistent_model_values_are_errors_before_use() {
    let d = tempfile::tempdir().expect("tmp");
    let v: Value = serde_json::from_str(
        &std::fs::read_to_string(golden().join("model-v1.json")).expect("read"),
    )
    .expect("json");
    let p = d.path().join("bad.json");
    type Edit = fn(&mut Value);
    let cases: [(Edit, &str); 7] = [
        (
            |v| {
                v["gmr"]["components"][0]["cov"]
                    .as_array_mut()
                    .expect("cov")
                    .pop();
            },
            "dimension mismatch",
        ),
        (
            |v| v["gmr"]["components"][1]["mean"] = serde_json::json!([0.0, 1.0]),
            "dimension mismatch",
        ),
        (
            |v| v["gmr"]["components"][0]["pi"] = serde_json::json!(-0.5),
            "weight",
        ),
        (
            |v| {
                let n = v["gmr"]["components"][0]["cov"]
                    .as_array()
                    .expect("cov")
                    .len();
                v["gmr"]["components"][0]["cov"] = Value::from(vec![0.0; n]);
            },
            "component 0",
        ),
        (|v| v["gmr"]["d"] = serde_json::json!(9), "not supported"),
        (
            |v| v["gmr"]["components"] = serde_json::json!([]),
            "no components",
        ),
        (
            |v| v["working_positions"][0]["cov"][0] = Value::Null,
            "bad.json",
        ),
    ];
    for (edit, want) in cases {
        let mut w = v.clone();
        edit(&mut w);
        std::fs::write(&p, serde_json::to_string(&w).expect("ser")).expect("write");
        let e = ModelFile::read(&p).expect_err(want).to_string();
        assert!(
            e.contains("bad.json") && e.contains(want),
            "{want:?} not in {e}"
        );
    }
}
