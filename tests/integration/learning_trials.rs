//! Figs. 12-14: the waiting time falls as the worker's motion is learned.
//!
//! The paper's participants did nine regular learning trials with the robot
//! running, then the test trials; its first learning trial ran on a system
//! that had learned nothing. Here trial 1 runs on [`Predictor::untrained`]
//! (the cell's scheduled working positions, no trajectory model: the
//! [`Untrained`] forecaster), and the last regular trial, 10, on the model
//! learned from trials 1-9, both closed loop at the cell's w with the
//! default adaptive rollout for the learned model.

use coworker::cell::Cell;
use coworker::io::recording::{read_worker, ReadOptions};
use coworker::plan::receding::Planner;
use coworker::plan::solver::SolveOptions;
use coworker::plan::Avoidance;
use coworker::predict::gmr::RolloutMode;
use coworker::predict::model::{
    evaluate, learn_sequence, Adaptive, Forecaster, GmrForecaster, LearnSettings, LearnStep,
    Learner, Predictor, Untrained,
};
use coworker::sim::{simulate, SimSettings};
use coworker::track::{prepare, Resampled};
use std::path::{Path, PathBuf};

const PARTICIPANTS: [&str; 5] = ["A", "B", "C", "D", "E"];

/// The shipped dataset's directory and cell.
fn dataset() -> (PathBuf, Cell) {
    dataset_named("paper-cell")
}

/// A shipped dataset's directory and cell.
fn dataset_named(name: &str) -> (PathBuf, Cell) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("datasets")
        .join(name);
    let cell = coworker::io::cell_file::load(&root.join("cell.toml")).expect("cell");
    (root, cell)
}

/// Trials `indices` of participant `p`, resampled.
fn tracks(
    root: &Path,
    cell: &Cell,
    p: &str,
    indices: std::ops::RangeInclusive<u32>,
) -> Vec<Resampled> {
    let opts = ReadOptions::from_cell(cell);
    let s = &cell.params().sensor;
    indices
        .map(|i| {
            let w = read_worker(&root.join(format!("{p}/trial_{i:02}")), &opts).expect("trial");
            prepare(&w.samples, s.dt_s, s.max_gap_periods).0
        })
        .collect()
}

/// `learn` trial by trial (the library's sequence, prequential ADE on every
/// anchor) with `learner`: one step per track, each with the model after
/// it. Every learning test runs with both learners: the robust one, the
/// default of `learn`, and the paper's Alg. 2, the default of `run`.
fn learn(cell: &Cell, learner: Learner, tracks: &[Resampled]) -> Vec<LearnStep> {
    learn_sequence(
        tracks,
        cell,
        &LearnSettings {
            learner,
            ..LearnSettings::default()
        },
        RolloutMode::MomentMatching,
        1,
        &coworker::Quiet,
    )
    .expect("learn")
}

/// Waiting per delivery segment (None: missed or unfinished), in cycle order.
fn waiting(
    cell: &coworker::cell::Cell,
    predictor: &Predictor,
    f: &mut dyn Forecaster,
    track: &Resampled,
) -> Vec<Option<f64>> {
    let mut planner = Planner::new(cell, Avoidance::Predicted, SolveOptions::closed_loop(), 0);
    planner.set_guard_every(coworker::plan::receding::DEFAULT_GUARD_EVERY);
    let run = simulate(
        predictor,
        f,
        track,
        cell,
        &mut planner,
        &SimSettings::default(),
    )
    .expect("simulate");
    let mut segs = run.segments.clone();
    segs.sort_by_key(|m| m.to);
    segs.iter().map(|m| m.waiting_s).collect()
}

/// Means over the segments finished in both trials (the same deliveries).
fn paired_means(a: &[Option<f64>], b: &[Option<f64>]) -> (f64, f64, usize) {
    let pairs: Vec<(f64, f64)> = a
        .iter()
        .zip(b)
        .filter_map(|(x, y)| Some(((*x)?, (*y)?)))
        .collect();
    let n = pairs.len() as f64;
    (
        pairs.iter().map(|p| p.0).sum::<f64>() / n,
        pairs.iter().map(|p| p.1).sum::<f64>() / n,
        pairs.len(),
    )
}

fn waiting_of_the_last_regular_trial_is_below_the_untrained_first(learner: Learner) {
    let (root, cell) = dataset();
    let mut fell = 0;
    let mut rows = Vec::new();
    for p in PARTICIPANTS {
        let trials = tracks(&root, &cell, p, 1..=10);
        let untrained = Predictor::untrained(&cell).expect("untrained");
        assert!(untrained.gmr.components.is_empty() && untrained.k == 0);
        let first = waiting(
            &cell,
            &untrained,
            &mut Untrained::from_cell(&cell),
            &trials[0],
        );
        let steps = learn(&cell, learner, &trials[..9]);
        let model = &steps[8].model;
        let mut f = Adaptive::new(GmrForecaster {
            compiled: model.gmr.compile(1e-9).expect("compile"),
            mode: RolloutMode::MomentMatching,
        });
        let last = waiting(&cell, model, &mut f, &trials[9]);
        // Compared on the deliveries both trials finished (an arm that never
        // arrives has no waiting time); at least two of the three.
        assert_eq!(first.len(), 3, "{p}: {first:?}");
        assert_eq!(last.len(), 3, "{p}: {last:?}");
        let (w1, w10, n) = paired_means(&first, &last);
        assert!(n >= 2, "{p}: {first:?} {last:?}");
        fell += usize::from(w10 < w1);
        let fmt = |v: &[Option<f64>]| {
            v.iter()
                .map(|w| w.map_or("-".into(), |w| format!("{w:.2}")))
                .collect::<Vec<String>>()
                .join(" ")
        };
        rows.push(format!(
            "{p}: trial 1 untrained [{}], trial 10 after 1-9 [{}] s; mean over the {n} both finished {w1:.2} -> {w10:.2} s",
            fmt(&first),
            fmt(&last)
        ));
    }
    eprintln!("{}", rows.join("\n"));
    assert!(
        fell >= 3,
        "waiting fell for {fell} of 5:\n{}",
        rows.join("\n")
    );
}

#[test]
fn the_untrained_forecaster_predicts_standing_still_with_the_new_unit_prior() {
    let (_, cell) = dataset();
    let mut f = Untrained::from_cell(&cell);
    let sigma = cell.params().predictor.gmr_sigma_ini_m;
    assert_eq!(f.history_len(), cell.params().predictor.d - 1);
    let recent = [
        nalgebra::Vector2::new(0.3, 0.9),
        nalgebra::Vector2::new(0.2, 0.9),
    ];
    let mut out = vec![coworker::predict::gmr::Step::default(); 70];
    f.forecast(&recent, &mut out);
    for s in &out {
        assert_eq!(
            s.mean, recent[0],
            "stays where last seen, not where it was heading"
        );
        assert_eq!(s.cov, nalgebra::Matrix2::identity() * sigma * sigma);
    }
    assert_eq!(f.inflation(), 1.0);
}

fn prediction_error_falls_once_a_trial_is_learned_then_levels(learner: Learner) {
    // The prequential curve of `learn` from its start: trial 1 predicted by
    // the untrained system, trial k by the model of trials 1..k-1.
    let (root, cell) = dataset();
    let t_p = cell.params().predictor.t_p_steps;
    let mut rows = Vec::new();
    for p in PARTICIPANTS {
        let trials = tracks(&root, &cell, p, 1..=9);
        let untrained = evaluate(&mut Untrained::from_cell(&cell), &trials[0], t_p, 1).ade(1.0);
        // Trials 2-9, each under the model of the trials before it.
        let learned: Vec<f64> = learn(&cell, learner, &trials)
            .iter()
            .filter_map(|st| st.prequential.map(|q| q.ade_1s))
            .collect();
        assert_eq!(learned.len(), 8);
        let worst = learned.iter().copied().fold(0.0, f64::max);
        rows.push(format!(
            "{p}: ADE@1s trial 1 untrained {:.3} m; trials 2-9, each under the model before it: {}",
            untrained,
            learned
                .iter()
                .map(|a| format!("{a:.3}"))
                .collect::<Vec<_>>()
                .join(" ")
        ));
        // One learned trial beats the untrained system on every later trial.
        assert!(worst < untrained, "{}", rows.join("\n"));
        // From trial 2 on the curve is level (printed; not asserted): this
        // dataset's walks repeat closely enough that one trial teaches them,
        // and the error left is mostly the departure times, which no
        // position history predicts.
    }
    eprintln!("{}", rows.join("\n"));
}

/// Accuracy on `track` of the model after learning step `step`.
fn held_out_under(
    step: &LearnStep,
    track: &Resampled,
    t_p: usize,
) -> coworker::predict::model::Accuracy {
    let mut f = GmrForecaster {
        compiled: step.model.gmr.compile(1e-9).expect("compile"),
        mode: RolloutMode::MomentMatching,
    };
    evaluate(&mut f, track, t_p, 1)
}

fn on_the_novice_dataset_prediction_error_falls_as_trials_are_learned(learner: Learner) {
    // `datasets/novice-cell`: the same cell, participants and draws as
    // paper-cell, but the workers are new to the task (habituation: trial
    // k's per-trial variation is 1 + 2 exp(-k / 2) times a practised
    // worker's, and their walks start bowed 0.15-0.35 m away from the arm,
    // settling as exp(-k / 2)). The held-out trial 10 is predicted by the
    // snapshots of trials 1..k: the model that has followed the worker's
    // habit forming predicts the practised walk better.
    let (root, cell) = dataset_named("novice-cell");
    let t_p = cell.params().predictor.t_p_steps;
    let mut rows = Vec::new();
    let mut prequential_fell = 0;
    for p in PARTICIPANTS {
        let trials = tracks(&root, &cell, p, 1..=10);
        let steps = learn(&cell, learner, &trials[..9]);
        let ade_under = |k: usize| {
            let a = held_out_under(&steps[k - 1], &trials[9], t_p);
            (a.ade(1.0), a.ade(2.0))
        };
        let curve: Vec<(usize, (f64, f64))> = [1, 3, 5, 9].map(|k| (k, ade_under(k))).into();
        let (first, last) = (curve[0].1, curve[3].1);
        // Trial k's prequential ADE@1s under the model of trials 1..k-1.
        let preq: Vec<f64> = steps
            .iter()
            .filter_map(|st| st.prequential.map(|q| q.ade_1s))
            .collect();
        assert_eq!(preq.len(), 8);
        let early = preq[..3].iter().sum::<f64>() / 3.0;
        let late = preq[5..].iter().sum::<f64>() / 3.0;
        prequential_fell += usize::from(late < early);
        rows.push(format!(
            "{p}: trial 10 ADE@1s/2s under snapshots {}; prequential ADE@1s trials 2-9 {} (mean 2-4 {early:.3}, 7-9 {late:.3})",
            curve
                .iter()
                .map(|(k, (a1, a2))| format!("{k}: {a1:.3}/{a2:.3}"))
                .collect::<Vec<_>>()
                .join(", "),
            preq.iter()
                .map(|a| format!("{a:.3}"))
                .collect::<Vec<_>>()
                .join(" ")
        ));
        // For every participant: the model of nine trials beats the model of
        // one on the held-out trial, by a fifth at 1 s.
        assert!(last.0 < 0.8 * first.0, "{}", rows.join("\n"));
        assert!(last.1 < first.1, "{}", rows.join("\n"));
    }
    eprintln!("{}", rows.join("\n"));
    assert_eq!(prequential_fell, 5, "{}", rows.join("\n"));
}

fn on_the_practised_dataset_one_trial_teaches_the_walks(learner: Learner) {
    // The contrast (paper-cell, practised workers whose walks repeat within a
    // few centimetres): the held-out trial 10 is predicted about as well by
    // the model of trial 1 as by that of trials 1-9 - the learning curve is
    // level after the first trial, which is why novice-cell exists.
    let (root, cell) = dataset();
    let t_p = cell.params().predictor.t_p_steps;
    for p in PARTICIPANTS {
        let trials = tracks(&root, &cell, p, 1..=10);
        let steps = learn(&cell, learner, &trials[..9]);
        let ade = |k: usize| held_out_under(&steps[k - 1], &trials[9], t_p).ade(1.0);
        let (a1, a9) = (ade(1), ade(9));
        eprintln!("{p}: paper-cell trial 10 ADE@1s under snapshot 1 {a1:.3}, 9 {a9:.3}");
        assert!((a9 - a1).abs() < 0.15 * a1, "{p}: {a1} {a9}");
    }
}

#[test]
fn waiting_of_the_last_regular_trial_is_below_the_untrained_first_alg2() {
    waiting_of_the_last_regular_trial_is_below_the_untrained_first(Learner::Paper)
}

#[test]
fn waiting_of_the_last_regular_trial_is_below_the_untrained_first_robust() {
    waiting_of_the_last_regular_trial_is_below_the_untrained_first(Learner::Robust)
}

#[test]
fn prediction_error_falls_once_a_trial_is_learned_then_levels_alg2() {
    prediction_error_falls_once_a_trial_is_learned_then_levels(Learner::Paper)
}

#[test]
fn prediction_error_falls_once_a_trial_is_learned_then_levels_robust() {
    prediction_error_falls_once_a_trial_is_learned_then_levels(Learner::Robust)
}

#[test]
fn on_the_novice_dataset_prediction_error_falls_as_trials_are_learned_alg2() {
    on_the_novice_dataset_prediction_error_falls_as_trials_are_learned(Learner::Paper)
}

#[test]
fn on_the_novice_dataset_prediction_error_falls_as_trials_are_learned_robust() {
    on_the_novice_dataset_prediction_error_falls_as_trials_are_learned(Learner::Robust)
}

#[test]
fn on_the_practised_dataset_one_trial_teaches_the_walks_alg2() {
    on_the_practised_dataset_one_trial_teaches_the_walks(Learner::Paper)
}

#[test]
fn on_the_practised_dataset_one_trial_teaches_the_walks_robust() {
    on_the_practised_dataset_one_trial_teaches_the_walks(Learner::Robust)
}
