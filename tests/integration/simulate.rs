//! `coworker simulate` at the process boundary on the shipped dataset.

use std::path::PathBuf;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_coworker");

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn run(args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .args(args)
        .current_dir(root())
        .output()
        .expect("spawn")
}

/// `coworker learn` of one participant's trials into `out`; must succeed.
fn learn(participant: &str, trials: &str, out: &std::path::Path) {
    let o = run(&[
        "learn",
        "datasets/paper-cell",
        "--participant",
        participant,
        "--trials",
        trials,
        "--out",
        out.to_str().expect("utf8"),
    ]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn simulate_writes_state_files_and_delivery_metrics() {
    let d = tempfile::tempdir().expect("tmp");
    let (models, out) = (d.path().join("m"), d.path().join("sim"));
    learn("E", "1-4", &models);
    let model = models.join("E/model_trial_04.json");
    let o = run(&[
        "simulate",
        "--model",
        model.to_str().expect("utf8"),
        "--dataset",
        "datasets/paper-cell",
        "--trials",
        "10",
        "--avoidance",
        "predicted,none",
        "--viz",
        "--out",
        out.to_str().expect("utf8"),
    ]);
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "{:?}: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
    for dir in ["predicted_w100", "none_w0"] {
        let df = coworker::io::table::read_parquet(
            &out.join(format!("{dir}/E/trial_10.sim.parquet")),
            "coworker.sim",
            1,
        )
        .expect("state file");
        assert!(df.height() > 1000, "{dir}: {} rows", df.height());
        let st = df
            .column("state")
            .expect("state")
            .str()
            .expect("str")
            .clone();
        assert!(
            (0..st.len()).any(|i| st.get(i) == Some("delivering")),
            "{dir} never delivers"
        );
        let t1 = df
            .column("theta1_rad")
            .expect("theta1")
            .f64()
            .expect("f64")
            .clone();
        let (lo, hi) = (-std::f64::consts::PI, std::f64::consts::PI);
        assert!((0..t1.len()).all(|i| t1.get(i).is_some_and(|v| (lo..=hi).contains(&v))));
    }
    let csv = std::fs::read_to_string(out.join("segments.csv")).expect("segments");
    let rows: Vec<Vec<&str>> = csv.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows[0][0], "avoidance");
    let col = |n: &str| rows[0].iter().position(|h| *h == n).expect(n);
    // The first delivery of each mode is Start -> Task 1 and ends with a waiting time.
    for mode in ["predicted", "none"] {
        let first = rows.iter().find(|r| r[0] == mode).expect("a delivery");
        assert_eq!((first[col("from")], first[col("to")]), ("Start", "Task 1"));
        let w: f64 = first[col("waiting_s")].parse().expect("finished delivery");
        assert!((0.0..5.0).contains(&w), "{mode}: waiting {w}");
    }
    // Without avoidance the end point comes closer to the worker than with it.
    let min_d = |mode: &str| {
        rows.iter()
            .filter(|r| r[0] == mode)
            .map(|r| r[col("min_distance_end_m")].parse::<f64>().expect("number"))
            .fold(f64::INFINITY, f64::min)
    };
    assert!(
        min_d("none") < min_d("predicted"),
        "none {} predicted {}",
        min_d("none"),
        min_d("predicted")
    );
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("simulate-summary.json")).expect("summary"),
    )
    .expect("json");
    assert_eq!(summary["format"], "coworker.simulate-summary");
    // The Foxglove replay: scene per sensor step, events, JSON with schemas.
    let viz = out.join("predicted_w100/E/trial_10.viz.mcap");
    let bytes = std::fs::read(&viz).expect("viz.mcap");
    let mut scenes = 0usize;
    let mut topics = std::collections::BTreeSet::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        topics.insert((
            m.channel.topic.clone(),
            m.channel.schema.as_ref().map(|s| s.name.clone()),
        ));
        let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json message");
        if m.channel.topic == "/coworker/scene" {
            scenes += 1;
            assert_eq!(v["entities"][0]["id"], "worker");
        }
    }
    assert!(topics.contains(&(
        "/coworker/scene".to_string(),
        Some("foxglove.SceneUpdate".to_string())
    )));
    assert!(topics.contains(&(
        "/coworker/events".to_string(),
        Some("foxglove.Log".to_string())
    )));
    let rows_df = coworker::io::table::read_parquet(
        &out.join("predicted_w100/E/trial_10.sim.parquet"),
        "coworker.sim",
        1,
    )
    .expect("state");
    // One scene per sensor step: the state file has 10 rows per 30 ms step.
    let steps = rows_df.height() / 3;
    assert!(
        scenes * 10 >= steps * 9 && scenes <= steps + 2,
        "{scenes} scenes, {} rows",
        rows_df.height()
    );
}

/// `--learn-online`: the first trial runs on the given model, each later one
/// on the model updated with the trials before it.
#[test]
fn learn_online_updates_the_model_between_trials() {
    let d = tempfile::tempdir().expect("tmp");
    let models = d.path().join("m");
    learn("C", "1-3", &models);
    let model = models.join("C/model_trial_03.json");
    let seg = |online: bool| {
        let out = d.path().join(if online { "on" } else { "off" });
        let mut args = vec![
            "simulate",
            "--model",
            model.to_str().expect("utf8"),
            "--dataset",
            "datasets/paper-cell",
            "--trials",
            "4,5",
            "--out",
            out.to_str().expect("utf8"),
        ];
        if online {
            args.push("--learn-online");
        }
        let o = run(&args);
        assert!(
            matches!(o.status.code(), Some(0) | Some(3)),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let csv = std::fs::read_to_string(out.join("segments.csv")).expect("segments");
        let rows = |trial: &str| {
            csv.lines()
                .filter(|l| l.split(',').nth(3) == Some(trial))
                .map(String::from)
                .collect::<Vec<_>>()
        };
        (rows("4"), rows("5"))
    };
    let (off4, off5) = seg(false);
    let (on4, on5) = seg(true);
    assert!(!off4.is_empty() && !off5.is_empty());
    assert_eq!(off4, on4, "the first trial uses the given model either way");
    assert_ne!(
        off5, on5,
        "the second trial runs on the model updated with the first"
    );
}

/// `--sigma-const-m` overrides the cell's Sigma_const for the
/// constant-variance mode: a wider constant potential keeps the arm farther
/// off (here: from finishing its deliveries), the value used is in the state
/// file's provenance, and a value that is no std is refused before anything
/// is written.
#[test]
fn sigma_const_override_is_checked_used_and_recorded() {
    let d = tempfile::tempdir().expect("tmp");
    let models = d.path().join("m");
    learn("A", "1-3", &models);
    let model = models.join("A/model_trial_03.json");
    let sim = |sigma: &str, out: &str| {
        let out = d.path().join(out);
        let flag = format!("--sigma-const-m={sigma}");
        let o = run(&[
            "simulate",
            "--model",
            model.to_str().expect("utf8"),
            "--dataset",
            "datasets/paper-cell",
            "--trials",
            "4",
            "--avoidance",
            "constant-variance",
            &flag,
            "--out",
            out.to_str().expect("utf8"),
        ]);
        (o, out)
    };
    for bad in ["0", "-0.1", "NaN", "inf", "match"] {
        let (o, out) = sim(bad, &format!("bad{bad}"));
        assert_eq!(o.status.code(), Some(2), "{bad}: a usage error");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains("--sigma-const-m"), "{bad}: {e}");
        assert!(!out.exists(), "nothing written for {bad}");
    }
    let finished = |out: &std::path::Path| {
        let csv = std::fs::read_to_string(out.join("segments.csv")).expect("segments");
        csv.lines()
            .skip(1)
            .filter(|l| l.split(',').nth(9) != Some(""))
            .count()
    };
    let (o, narrow) = sim("0.02", "narrow");
    assert!(matches!(o.status.code(), Some(0) | Some(3)));
    let (o, wide) = sim("0.3", "wide");
    assert!(matches!(o.status.code(), Some(0) | Some(3)));
    assert!(
        finished(&narrow) > finished(&wide),
        "a 0.3 m constant potential holds the arm off the targets: {} vs {}",
        finished(&narrow),
        finished(&wide)
    );
    // The provenance (JSON in the Parquet footer's key-value metadata, stored
    // as plain text) carries the planner parameters as run.
    let state = |out: &std::path::Path| {
        let f = out.join("constant-variance_w100/A/trial_04.sim.parquet");
        String::from_utf8_lossy(&std::fs::read(&f).expect("state file")).into_owned()
    };
    assert!(state(&wide).contains("\"sigma_const_m\":0.3"));
    assert!(state(&narrow).contains("\"sigma_const_m\":0.02"));
    // `matched`: the median predicted std of the rollout over the learned
    // trials 1-3, computed here by the library on the same tracks.
    let (o, matched) = sim("matched", "matched");
    assert!(
        matches!(o.status.code(), Some(0) | Some(3)),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let cell =
        coworker::io::cell_file::load(&root().join("datasets/paper-cell/cell.toml")).expect("cell");
    let mf = coworker::io::model_file::ModelFile::read(&model).expect("model");
    let predictor = mf.predictor(&cell, &model).expect("predictor");
    let opts = coworker::io::recording::ReadOptions::from_cell(&cell);
    let sp = &cell.params().sensor;
    let tracks: Vec<_> = (1..=3)
        .map(|i| {
            let w = coworker::io::recording::read_worker(
                &root().join(format!("datasets/paper-cell/A/trial_{i:02}")),
                &opts,
            )
            .expect("trial");
            coworker::track::prepare(&w.samples, sp.dt_s, sp.max_gap_periods).0
        })
        .collect();
    let g = coworker::predict::model::GmrForecaster {
        compiled: predictor.gmr.compile(1e-9).expect("compile"),
        mode: coworker::predict::gmr::RolloutMode::MomentMatching,
    };
    let mut f = coworker::predict::model::Adaptive::new(g);
    let want = coworker::predict::model::median_predicted_std(
        &mut f,
        &tracks.iter().collect::<Vec<_>>(),
        cell.params().predictor.t_p_steps,
    )
    .expect("anchors");
    assert!(want > 0.005 && want < 0.1, "a GMR's typical std: {want}");
    let text = state(&matched);
    let at = text.find("\"sigma_const_m\":").expect("recorded") + "\"sigma_const_m\":".len();
    let got: f64 = text[at..]
        .split([',', '}'])
        .next()
        .and_then(|v| v.parse().ok())
        .expect("a number");
    assert!((got - want).abs() < 1e-12, "matched {got} against {want}");
    assert!(text.contains("\"sigma_const_from\":\"matched\""));
    // The untrained snapshot has no predicted variance to match.
    let o = run(&[
        "simulate",
        "--model",
        models.join("A/model_trial_00.json").to_str().expect("utf8"),
        "--dataset",
        "datasets/paper-cell",
        "--trials",
        "4",
        "--sigma-const-m",
        "matched",
        "--out",
        d.path().join("m0").to_str().expect("utf8"),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("learned trials"));
    assert!(!d.path().join("m0").exists());
}
