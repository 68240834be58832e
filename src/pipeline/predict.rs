//! `coworker predict`: the predictor run causally over held-out trials, a
//! trajectory file per trial and accuracy/calibration metrics against the
//! baselines: the two-sample constant velocity (`constant_velocity`), the
//! least-squares window (`cv_window`) and the Kalman filter (`kalman_cv`),
//! all fitted on the model's learned trials.

use super::files::BaselineParams;
use super::files::{
    write_json, Abnormality, Header, MetricsRow, PredictMetrics, METRICS_FORMAT, METRICS_SCHEMA,
};
use super::{Mode, ModelInputs, ModelRun, Outcome};
use crate::io::manifest::InputRef;
use crate::io::table::{write_csv, write_parquet};
use crate::predict::baselines::{Anchor, KalmanCv, WindowCv};
use crate::predict::gmr::{Compiled, RolloutMode};
use crate::predict::model::{
    evaluate, Accuracy, Adaptive, Calibrated, Calibration, ConstantVelocity, GmrForecaster, Metrics,
};
use crate::predict::online;
use crate::predict::tape::{PrefixReplayer, Recorder, Replayer, Tape};
use crate::track::Resampled;
use anyhow::Result;
use polars::prelude::Column;

/// Schema version of `coworker.trajectory` Parquet files.
const TRAJECTORY_SCHEMA: u32 = 1;

/// `predict`'s parameters.
#[derive(Debug, Clone)]
pub struct Predict {
    /// The model, dataset and trials.
    pub run: ModelRun,
    /// Output directory: trajectory Parquet per trial, metrics.csv and metrics.json.
    pub out: std::path::PathBuf,
    /// Rollout mode of the written trajectories.
    pub mode: Mode,
    /// Write every N-th anchor's rollout to the trajectory file (metrics use every anchor).
    pub table_stride: usize,
}

/// Runs the snapshot causally over the selected trials.
pub fn run(a: &Predict) -> Result<Outcome> {
    run_with(a, &super::simulate::ForecastCache::new(0))
}

/// [`run`], the causal moment-matching rollouts replayed from (or recorded
/// into) `cache`, which `coworker run` shares with the closed loops of the
/// same snapshot ([`super::simulate::raw_rollout_key`]).
pub fn run_with(a: &Predict, cache: &super::simulate::ForecastCache) -> Result<Outcome> {
    let inp = ModelInputs::load(&a.run)?;
    let model_ref = InputRef::of(&a.run.model)?;
    let (model, predictor, cell, trials, root) = (
        &inp.model,
        &inp.predictor,
        &inp.cell,
        &inp.trials,
        &inp.root,
    );
    let t_p = cell.params().predictor.t_p_steps;
    let load = |rel: &str| inp.track(rel);
    // The baseline's per-horizon variance comes from the model's own training trials.
    let training: Vec<Resampled> = model
        .trials_seen
        .iter()
        .map(|t| load(t).map(|x| x.0))
        .collect::<Result<_>>()?;
    let refs: Vec<&Resampled> = training.iter().collect();
    let mut cv = ConstantVelocity::fit(&refs, t_p);
    // The fair baselines, fitted on the same trials: the least-squares
    // window (window and anchor chosen by their causal error) and the
    // constant-velocity Kalman filter (q, r by maximum likelihood).
    let mut cv_window = WindowCv::fit(&refs, t_p);
    let mut kalman = KalmanCv::fit(&refs, t_p, cell.dt_s());
    let baselines = BaselineParams {
        cv_window_samples: cv_window.window,
        cv_window_s: cv_window.window as f64 * cell.dt_s(),
        cv_window_anchor: cv_window.anchor,
        kalman_q_m2_s3: kalman.params.q,
        kalman_r_m: kalman.params.r.sqrt(),
    };
    if !training.is_empty() {
        a.run.lines.err(&format!(
        "fair baselines on the {} learned trials: least-squares window {} samples ({:.2} s, from the {}), Kalman q = {:.3} m^2/s^3, measurement std {:.4} m",
        refs.len(),
        baselines.cv_window_samples,
        baselines.cv_window_s,
        match baselines.cv_window_anchor { Anchor::Last => "last observation", Anchor::Fitted => "fitted line" },
        baselines.kalman_q_m2_s3,
        baselines.kalman_r_m
    ));
    }
    // The chosen mode runs causally (trajectory file, detection,
    // abnormality); the other two are scored on the same anchors.
    let mode = a.mode;
    let calibration = model.calibration.as_ref();
    let mut f = super::forecaster(predictor, calibration, mode, cell)?;
    // The untrained snapshot forecasts with `Untrained` in every mode: one
    // row, labelled for what ran, instead of four identical gmr_* rows.
    let untrained = predictor.is_untrained();
    let label = if untrained {
        "untrained".to_string()
    } else {
        format!("gmr_{mode:?}")
    };
    let mut others = [
        Mode::Paper,
        Mode::MomentMatching,
        Mode::Calibrated,
        Mode::Adaptive,
    ]
    .into_iter()
    .filter(|&m| m != mode && !untrained)
    .map(|m| Ok((m, super::forecaster(predictor, calibration, m, cell)?)))
    .collect::<Result<Vec<_>>>()?;
    let both = |m: Mode| others.iter().any(|(o, _)| *o == m);
    let shared_mm = (both(Mode::Calibrated) && both(Mode::Adaptive))
        .then(|| predictor.gmr.compile(1e-9))
        .transpose()?;
    let names: Vec<String> = cell.positions().iter().map(|p| p.name.clone()).collect();
    let (mut rows, mut json) = (Vec::new(), Vec::new());
    let mut totals: Vec<(String, Accuracy)> = Vec::new();
    let mut warned = false;
    for t in trials {
        let (track, w) = load(&t.path)?;
        warned |= w;
        let truth = |ts: f64| {
            t.segments
                .iter()
                .find(|sg| ts >= sg.start_s && ts <= sg.end_s)
                .and_then(|sg| names.iter().position(|n| *n == sg.task))
        };
        let has_truth = !t.segments.is_empty();
        // With moment matching as the causal mode its rollouts are recorded:
        // the calibrated and adaptive rows below scale the same ones.
        let truth = has_truth.then_some(&truth as &dyn Fn(f64) -> Option<usize>);
        let (r, causal_mm) = if shared_mm.is_some() && mode == Mode::MomentMatching {
            let key = super::simulate::raw_rollout_key(&model_ref, &root.join(&t.path));
            cache.with_forecasts(Some(key), f.as_mut(), |f| {
                let mut rec = Recorder::new(f);
                let r = online::run(predictor, &mut rec, &track, cell, truth, a.table_stride);
                Ok::<_, std::convert::Infallible>((r, Some(rec.into_tape())))
            })?
        } else {
            let r = online::run(predictor, f.as_mut(), &track, cell, truth, a.table_stride);
            (r, None)
        };
        let tb = &r.table;
        let cols = vec![
            Column::new("t_s".into(), &tb.t_s),
            Column::new("step".into(), &tb.step),
            Column::new("mean_x_m".into(), &tb.mean_x),
            Column::new("mean_y_m".into(), &tb.mean_y),
            Column::new("cov_xx_m2".into(), &tb.cov_xx),
            Column::new("cov_xy_m2".into(), &tb.cov_xy),
            Column::new("cov_yy_m2".into(), &tb.cov_yy),
            Column::new("truth_x_m".into(), &tb.truth_x),
            Column::new("truth_y_m".into(), &tb.truth_y),
            Column::new("task".into(), &tb.task),
            Column::new("t_a_steps".into(), &tb.t_a_steps),
            Column::new("abnormality_d2".into(), &tb.abnormality_d2),
        ];
        let prov = serde_json::json!({"command": "coworker predict", "model": &model_ref, "recording": InputRef { path: t.path.clone(), ..InputRef::of(&root.join(&t.path))? }, "mode": format!("{mode:?}"), "forecaster": if untrained { "untrained" } else { "gmr" }, "participant": t.participant, "trial": t.index, "label": t.label});
        let out = crate::io::untrusted::out_path(
            &a.out,
            &[
                &t.participant,
                &format!("trial_{:02}.trajectory.parquet", t.index),
            ],
        )?;
        write_parquet(
            &out,
            cols,
            "coworker.trajectory",
            TRAJECTORY_SCHEMA,
            &prov.to_string(),
        )?;
        let abn = &r.abnormality;
        let abn_frac = abn
            .iter()
            .filter(|&&d| d > predictor.working.threshold())
            .count() as f64
            / abn.len().max(1) as f64;
        let mut per = vec![(label.clone(), r.accuracy.clone())];
        // The calibrated and adaptive rows scale the same moment-matching
        // rollouts: when both are scored, each anchor's is computed once.
        let shared = shared_mm
            .as_ref()
            .map(|c| calibrated_and_adaptive(c, calibration, &track, t_p, causal_mm.as_ref()));
        for (m, g) in others.iter_mut() {
            let acc = match (*m, &shared) {
                (Mode::Calibrated, Some((c, _))) => c.clone(),
                (Mode::Adaptive, Some((_, ad))) => ad.clone(),
                _ => evaluate(g.as_mut(), &track, t_p, 1),
            };
            per.push((format!("gmr_{m:?}"), acc));
        }
        per.push((
            "constant_velocity".to_string(),
            evaluate(&mut cv, &track, t_p, 1),
        ));
        // The fair baselines are fitted on the learned trials; an untrained
        // snapshot has none, so they are not scored (their defaults would
        // repeat the two-sample row).
        if !training.is_empty() {
            per.push((
                "cv_window".to_string(),
                evaluate(&mut cv_window, &track, t_p, 1),
            ));
            per.push((
                "kalman_cv".to_string(),
                evaluate(&mut kalman, &track, t_p, 1),
            ));
        }
        let abn_summary = Some((
            abn.iter().copied().fold(0.0, f64::max),
            abn.iter().sum::<f64>() / abn.len().max(1) as f64,
            abn_frac,
        ));
        // Task detection and abnormality belong to the causal run, i.e. the first row.
        for (k, (method, acc)) in per.into_iter().enumerate() {
            let mx = acc.metrics();
            let det = if k == 0 { r.detection } else { None };
            rows.push(row(
                &format!("{}/{}", t.participant, t.index),
                &format!("{:?}", t.label).to_lowercase(),
                &method,
                &mx,
                det.map(|d| (d.precision(), d.recall())),
                abn_summary.filter(|_| k == 0),
            ));
            json.push(MetricsRow {
                trial: t.path.clone(),
                label: Some(t.label),
                method: method.clone(),
                metrics: mx,
                detection: det,
                abnormality_h1: abn_summary.filter(|_| k == 0).map(|(max, mean, frac)| {
                    Abnormality {
                        max,
                        mean,
                        fraction_above: frac,
                    }
                }),
            });
            match totals.iter_mut().find(|(n, _)| *n == method) {
                Some((_, tot)) => tot.merge(&acc),
                None => totals.push((method, acc)),
            }
        }
    }
    for (method, acc) in &totals {
        rows.push(row("all", "", method, &acc.metrics(), None, None));
        json.push(MetricsRow {
            trial: "all".into(),
            label: None,
            method: method.clone(),
            metrics: acc.metrics(),
            detection: None,
            abnormality_h1: None,
        });
    }
    let header = [
        "trial",
        "label",
        "method",
        "anchors",
        "ade_0_5s_m",
        "ade_1s_m",
        "ade_2s_m",
        "fde_0_5s_m",
        "fde_1s_m",
        "fde_2s_m",
        "mean_nll",
        "median_nll",
        "cov50_1s",
        "cov90_1s",
        "cov95_0_5s",
        "cov95_1s",
        "cov95_2s",
        "task_precision",
        "task_recall",
        "abnormality_max",
        "abnormality_mean",
        "abnormality_fraction",
    ];
    write_csv(&a.out.join("metrics.csv"), &header, &rows)?;
    write_json(
        &a.out.join("metrics.json"),
        &PredictMetrics {
            header: Header::new(METRICS_FORMAT, METRICS_SCHEMA),
            model: model_ref.clone(),
            baselines: (!training.is_empty()).then_some(baselines),
            rows: json,
        },
    )?;
    a.run.lines.out(&header[..10].join("  "));
    for r in rows.iter().filter(|r| r[0] == "all" || trials.len() <= 5) {
        a.run.lines.out(&r[..10].join("  "));
    }
    Ok(Outcome::from_warned(warned))
}

fn row(
    trial: &str,
    label: &str,
    method: &str,
    m: &Metrics,
    det: Option<(f64, f64)>,
    abn: Option<(f64, f64, f64)>,
) -> Vec<String> {
    let f = |v: f64| format!("{v:.4}");
    let o = |v: Option<f64>| v.map(f).unwrap_or_default();
    vec![
        trial.into(),
        label.into(),
        method.into(),
        m.anchors.to_string(),
        f(m.ade_0_5s),
        f(m.ade_1s),
        f(m.ade_2s),
        f(m.fde_0_5s),
        f(m.fde_1s),
        f(m.fde_2s),
        f(m.mean_nll),
        f(m.median_nll),
        f(m.cov50_1s),
        f(m.cov90_1s),
        f(m.cov95_0_5s),
        f(m.cov95_1s),
        f(m.cov95_2s),
        o(det.map(|d| d.0)),
        o(det.map(|d| d.1)),
        o(abn.map(|a| a.0)),
        o(abn.map(|a| a.1)),
        o(abn.map(|a| a.2)),
    ]
}

/// The `calibrated` and `adaptive` rows of one track from a single
/// moment-matching rollout per anchor: the calibrated evaluation records the
/// rollouts it scales, the adaptive one replays them (the same calls, so the
/// same values as two separate forecasters). With `causal`, the causal
/// run's moment-matching rollouts of the same track, the calibrated
/// evaluation takes its rollouts from there (each the first steps of the
/// causal run's at the same anchor).
fn calibrated_and_adaptive(
    compiled: &Compiled,
    calibration: Option<&Calibration>,
    track: &Resampled,
    t_p: usize,
    causal: Option<&Tape>,
) -> (Accuracy, Accuracy) {
    let mut mm = GmrForecaster {
        compiled: compiled.clone(),
        mode: RolloutMode::MomentMatching,
    };
    let empty = Tape::default();
    let mut from_causal = PrefixReplayer::new(&mut mm, causal.unwrap_or(&empty));
    let mut cal = Calibrated::new(Recorder::new(&mut from_causal), calibration);
    let calibrated = evaluate(&mut cal, track, t_p, 1);
    let tape = cal.inner.into_tape();
    let mut live = GmrForecaster {
        compiled: compiled.clone(),
        mode: RolloutMode::MomentMatching,
    };
    let mut ad = Adaptive::new(Replayer::new(&mut live, &tape));
    let adaptive = evaluate(&mut ad, track, t_p, 1);
    (calibrated, adaptive)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shared rollouts give the rows two separate forecasters give,
    /// with and without a calibration, and the adaptive row is not the
    /// calibrated one (the replay feeds each wrapper its own scaling).
    #[test]
    fn calibrated_and_adaptive_rows_equal_separate_forecasters() {
        let (cell, tr, pred, _) = crate::predict::online::walk_fixture(60);
        let t_p = cell.params().predictor.t_p_steps;
        let compiled = pred.gmr.compile(1e-9).expect("compile");
        let mm = || GmrForecaster {
            compiled: compiled.clone(),
            mode: RolloutMode::MomentMatching,
        };
        let scaled = Calibration {
            quantile: 0.9,
            scale: (0..t_p).map(|h| 1.0 + 0.05 * h as f64).collect(),
            samples: 100,
            regions: (0..t_p).map(|_| [1.4, 4.6, 6.0]).collect(),
        };
        // The causal run's moment-matching rollouts, as `run` records them.
        let mut live = mm();
        let mut rec = Recorder::new(&mut live);
        online::run(&pred, &mut rec, &tr, &cell, None, 10);
        let causal = rec.into_tape();
        for c in [None, Some(&scaled)] {
            let cal_alone = evaluate(&mut Calibrated::new(mm(), c), &tr, t_p, 1);
            let ad_alone = evaluate(&mut Adaptive::new(mm()), &tr, t_p, 1);
            for tape in [None, Some(&causal)] {
                let (cal, ad) = calibrated_and_adaptive(&compiled, c, &tr, t_p, tape);
                assert_eq!(cal, cal_alone);
                assert_eq!(ad, ad_alone);
            }
            assert!(cal_alone.anchors() > 100, "{}", cal_alone.anchors());
        }
        let (cal, ad) = calibrated_and_adaptive(&compiled, Some(&scaled), &tr, t_p, None);
        assert_ne!(cal, ad);
        // Every calibrated call is served from the causal tape (each
        // anchor's rollout is the first steps of the causal one).
        let mut inner = mm();
        let mut pr = PrefixReplayer::new(&mut inner, &causal);
        let n = evaluate(&mut pr, &tr, t_p, 1).anchors();
        assert_eq!(pr.served() as u64, n);
    }
}
