//! `coworker learn` and the versioned model file.

use coworker::cell::CellParams;
use coworker::io::model_file::{ModelFile, ModelFileError};
use coworker::predict::gmr::{RolloutMode, Step};
use nalgebra::Vector2;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_coworker");

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn golden_v1_model_file_keeps_loading_and_round_trips_exactly() {
    let path = root().join("tests/fixtures/model-v1.json");
    let m = ModelFile::read(&path).expect("golden model file");
    // Written by schema 1, migrated on read (no calibration, absolute frame).
    assert_eq!(m.schema_version, coworker::io::model_file::SCHEMA_VERSION);
    assert!(m.calibration.is_none());
    assert_eq!(m.gmr.frame, coworker::predict::gmr::GmrFrame::Absolute);
    assert_eq!(
        m.predictor.gmr_frame,
        coworker::predict::gmr::GmrFrame::Absolute
    );
    assert_eq!(m.trials_seen, vec!["B/trial_01", "B/trial_02"]);
    let cell = CellParams::default().check().expect("cell");
    let p = m.predictor(&cell, &path).expect("predictor");
    let mut c = p.gmr.compile(1e-9).expect("compile");
    let recent = [
        Vector2::new(-1.0, 1.05),
        Vector2::new(-1.03, 1.06),
        Vector2::new(-1.06, 1.07),
    ];
    let mut out = [Step::default(); 70];
    c.rollout(&recent, RolloutMode::MomentMatching, &mut out);
    assert!(out
        .iter()
        .all(|s| s.mean.iter().all(|v| v.is_finite()) && s.cov.cholesky().is_some()));
    // Exact f64 round trip through a write.
    let d = tempfile::tempdir().expect("tmp");
    let q = d.path().join("m.json");
    m.write(&q, false).expect("write");
    assert_eq!(ModelFile::read(&q).expect("read"), m);
    assert!(matches!(
        m.write(&q, false),
        Err(ModelFileError::Exists { .. })
    ));
}

#[test]
fn model_file_probe_rejects_other_kinds_and_newer_versions() {
    let p = Path::new("x.json");
    let e = ModelFile::parse(r#"{"format":"coworker.manifest","schema_version":1}"#, p)
        .expect_err("kind");
    assert!(
        e.to_string().contains("coworker.manifest") && e.to_string().contains("x.json"),
        "{e}"
    );
    let e = ModelFile::parse(r#"{"format":"coworker.model","schema_version":7}"#, p)
        .expect_err("newer");
    assert!(e.to_string().contains("newer"), "{e}");
    assert!(ModelFile::parse("not json", p).is_err());
}

#[test]
fn learn_writes_a_snapshot_per_trial_and_the_learning_curve() {
    let d = tempfile::tempdir().expect("tmp");
    let out = d.path().join("models");
    let args = |force: bool| {
        let mut v = vec![
            "learn",
            "datasets/paper-cell",
            "--participant",
            "A",
            "--trials",
            "1-4",
            "--out",
            out.to_str().expect("utf8"),
        ];
        if force {
            v.push("--force");
        }
        Command::new(BIN)
            .args(v)
            .current_dir(root())
            .output()
            .expect("spawn")
    };
    let o = args(false);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let curve = std::fs::read_to_string(out.join("A/learning_curve.csv")).expect("curve");
    let rows: Vec<&str> = curve.lines().collect();
    assert_eq!(rows.len(), 5, "header + 4 trials");
    // The first trial has no prequential score, the others do.
    assert!(rows[1].ends_with(",,,,,"), "{}", rows[1]);
    let ade: f64 = rows[2]
        .split(',')
        .nth(9)
        .expect("column")
        .parse()
        .expect("number");
    assert!(ade > 0.0 && ade < 0.5, "{ade}");
    for i in 1..=4 {
        let m = ModelFile::read(&out.join(format!("A/model_trial_{i:02}.json"))).expect("snapshot");
        assert_eq!(m.trials_seen.len(), i);
        assert_eq!(m.k, i as u64);
        assert_eq!(m.provenance.inputs.len(), i);
    }
    let o = args(false);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    // Same inputs and seed: byte-identical snapshots.
    let before = std::fs::read(out.join("A/model_trial_04.json")).expect("read");
    assert_eq!(args(true).status.code(), Some(0));
    assert_eq!(
        std::fs::read(out.join("A/model_trial_04.json")).expect("read"),
        before
    );
}

#[test]
fn predict_writes_trajectories_and_metrics_with_the_baseline() {
    let d = tempfile::tempdir().expect("tmp");
    let (models, pred) = (d.path().join("m"), d.path().join("p"));
    let o = Command::new(BIN)
        .args([
            "learn",
            "datasets/paper-cell",
            "--participant",
            "C",
            "--out",
            models.to_str().expect("utf8"),
        ])
        .current_dir(root())
        .output()
        .expect("spawn");
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let model = models.join("C/model_trial_09.json");
    let o = Command::new(BIN)
        .args([
            "predict",
            "--model",
            model.to_str().expect("utf8"),
            "--dataset",
            "datasets/paper-cell",
            "--out",
            pred.to_str().expect("utf8"),
        ])
        .current_dir(root())
        .output()
        .expect("spawn");
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // One trajectory file per held-out trial (10 regular, 11-14 irregular), probed on read.
    for i in 10..=14 {
        let p = pred.join(format!("C/trial_{i:02}.trajectory.parquet"));
        let df =
            coworker::io::table::read_parquet(&p, "coworker.trajectory", 1).expect("trajectory");
        assert!(
            df.height() > 1000 * 70 / 20,
            "{}: {} rows",
            p.display(),
            df.height()
        );
        for c in [
            "t_s",
            "step",
            "mean_x_m",
            "cov_xx_m2",
            "truth_x_m",
            "task",
            "t_a_steps",
            "abnormality_d2",
        ] {
            assert!(df.column(c).is_ok(), "{c} missing");
        }
        assert!(coworker::io::table::read_parquet(&p, "coworker.plan", 1).is_err());
    }
    let csv = std::fs::read_to_string(pred.join("metrics.csv")).expect("metrics");
    let rows: Vec<Vec<&str>> = csv.lines().map(|l| l.split(',').collect()).collect();
    let col = |name: &str| rows[0].iter().position(|h| *h == name).expect("column");
    let all = |method: &str| {
        rows.iter()
            .find(|r| r[0] == "all" && r[2] == method)
            .expect("overall row")
            .clone()
    };
    let (g, cv) = (all("gmr_MomentMatching"), all("constant_velocity"));
    let ade = |r: &Vec<&str>, c: &str| r[col(c)].parse::<f64>().expect("number");
    assert!(
        ade(&g, "ade_1s_m") < ade(&cv, "ade_1s_m") && ade(&g, "ade_2s_m") < ade(&cv, "ade_2s_m")
    );
    // Task detection (on the causal run: the default mode, calibrated)
    // against the ground-truth segments of the regular test trial.
    let t10 = rows
        .iter()
        .find(|r| r[0] == "C/10" && r[2] == "gmr_Calibrated")
        .expect("trial 10");
    let (p, r) = (
        t10[col("task_precision")].parse::<f64>().expect("p"),
        t10[col("task_recall")].parse::<f64>().expect("r"),
    );
    assert!(p > 0.8 && r > 0.7, "precision {p} recall {r}");
}

/// `learn --batch`: one model of all selected trials, calibrated by 4-fold
/// cross-validation, with the trials in its provenance; usable by predict;
/// refused over an existing file without --force; fewer trials than folds
/// learn but warn (exit 3) that there is no calibration.
#[test]
fn batch_learning_writes_one_calibrated_model() {
    let d = tempfile::tempdir().expect("tmp");
    let out = d.path().join("m");
    let run = |args: &[&str]| {
        Command::new(BIN)
            .args(args)
            .current_dir(root())
            .output()
            .expect("spawn")
    };
    let learn = |trials: &str, force: bool| {
        let mut a = vec![
            "learn",
            "datasets/paper-cell",
            "--participant",
            "D",
            "--trials",
            trials,
            "--batch",
            "--out",
            out.to_str().expect("utf8"),
        ];
        if force {
            a.push("--force");
        }
        run(&a)
    };
    let o = learn("1-6", false);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let path = out.join("D/model_batch.json");
    let m = ModelFile::read(&path).expect("batch model");
    assert_eq!(m.trials_seen.len(), 6);
    assert_eq!(m.k, 1, "one batch fit, no online update");
    assert_eq!(m.provenance.command, "coworker learn --batch");
    assert_eq!(m.provenance.inputs.len(), 6);
    let cal = m.calibration.as_ref().expect("cross-validated calibration");
    assert_eq!(cal.scale.len(), 70);
    // The file is what predict takes.
    let pred = d.path().join("p");
    let o = run(&[
        "predict",
        "--model",
        path.to_str().expect("utf8"),
        "--dataset",
        "datasets/paper-cell",
        "--trials",
        "10",
        "--out",
        pred.to_str().expect("utf8"),
    ]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(pred.join("D/trial_10.trajectory.parquet").is_file());
    // No silent overwrite.
    let before = std::fs::read(&path).expect("model");
    let o = learn("1-2", false);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert_eq!(std::fs::read(&path).expect("model"), before, "untouched");
    // Two trials: learned, uncalibrated, a warning.
    let o = learn("1-2", true);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("no calibration"));
    let m = ModelFile::read(&path).expect("batch model");
    assert!(m.calibration.is_none() && m.trials_seen.len() == 2);
}

#[test]
fn the_untrained_snapshot_loads_and_only_it_may_have_no_units() {
    // learn writes model_trial_00.json: no trial seen, k = 0, no GMR units.
    let d = tempfile::tempdir().expect("tmp");
    let o = Command::new(BIN)
        .args(["learn", "--participant", "B", "--trials", "1-2", "--out"])
        .arg(d.path())
        .arg(root().join("datasets/paper-cell"))
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let p = d.path().join("B/model_trial_00.json");
    let m = ModelFile::read(&p).expect("untrained snapshot");
    assert!(m.trials_seen.is_empty() && m.k == 0 && m.gmr.components.is_empty());
    assert_eq!(m.participant, "B");
    // predict from it: one row labelled `untrained` (not four identical
    // gmr_* ones), beside the constant-velocity baseline.
    let pred = d.path().join("pred");
    let o = Command::new(BIN)
        .args(["predict", "--model"])
        .arg(&p)
        .args([
            "--dataset",
            "datasets/paper-cell",
            "--trials",
            "10",
            "--out",
        ])
        .arg(&pred)
        .current_dir(root())
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(pred.join("metrics.csv")).expect("metrics");
    let methods: Vec<&str> = csv
        .lines()
        .skip(1)
        .filter(|l| l.starts_with("B/10,"))
        .map(|l| l.split(',').nth(2).expect("method"))
        .collect();
    assert_eq!(methods, ["untrained", "constant_velocity"], "{csv}");
    let first = ModelFile::read(&d.path().join("B/model_trial_01.json")).expect("first");
    // Its working positions are the cell's schedule, before any update.
    assert_eq!(m.working_updates, 0);
    assert_eq!(m.working_positions.len(), first.working_positions.len());
    // The same file with a trial seen (or k > 0) but no units is refused.
    let text = std::fs::read_to_string(&p).expect("text");
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("json");
    v["k"] = serde_json::json!(1);
    let e = ModelFile::parse(&v.to_string(), &p).expect_err("no units with k = 1");
    assert!(
        e.to_string().contains("no components") && e.to_string().contains("model_trial_00"),
        "{e}"
    );
}

/// A cell with input smoothing: `learn` writes the window and the measured
/// residual into the model, which reads back through the same types, and
/// `predict` forecasts with the longer history it needs.
#[test]
fn learn_with_input_smoothing_records_the_window_and_its_residual() {
    let d = tempfile::tempdir().expect("tmp");
    let ds = root().join("datasets/paper-cell");
    let text = std::fs::read_to_string(ds.join("cell.toml")).expect("cell");
    assert!(
        text.contains("\ngmr_frame = "),
        "the shipped cell sets gmr_frame"
    );
    let cell = d.path().join("cell.toml");
    std::fs::write(
        &cell,
        text.replacen(
            "\ngmr_frame = ",
            "\ninput_smoothing_steps = 10\ngmr_frame = ",
            1,
        ),
    )
    .expect("write cell");
    let out = d.path().join("models");
    let o = Command::new(BIN)
        .args([
            "learn",
            ds.to_str().expect("utf8"),
            "--participant",
            "B",
            "--trials",
            "1-3",
        ])
        .arg("--cell")
        .arg(&cell)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run learn");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let path = out.join("B/model_trial_03.json");
    let m = ModelFile::read(&path).expect("model");
    assert_eq!(m.predictor.input_smoothing_steps, 10);
    assert_eq!(m.gmr.smoothing, 10);
    // The generated tracker noise is 1 cm per axis; white noise alone gives
    // (1 cm)^2 (1 - 2 c_9 + sum c_i^2) = 0.65e-4 m^2 for w = 10; stops and
    // turns add the smoothing's bias.
    let r = m.gmr.smoothing_residual_m2;
    assert!((3e-5..3e-4).contains(&r), "residual {r}");
    let text = serde_json::to_string_pretty(&m).expect("ser");
    assert_eq!(ModelFile::parse(&text, &path).expect("again"), m);
    let o = Command::new(BIN)
        .args(["predict", "--model"])
        .arg(&path)
        .args(["--dataset", ds.to_str().expect("utf8"), "--trials", "11"])
        .arg("--cell")
        .arg(&cell)
        .arg("--out")
        .arg(d.path().join("pred"))
        .output()
        .expect("run predict");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let metrics = std::fs::read_to_string(d.path().join("pred/metrics.csv")).expect("metrics");
    assert!(metrics.contains("gmr_Calibrated"), "{metrics}");
}
