//! Real walking: the CITR point-to-point clips (../shared/data/citr-p2p-uni,
//! 29.97 fps, resampled to 33.3 Hz). The files' person numbers are per clip,
//! not per human, so everyone's clips 01-03 are learned in clip order into one
//! model and every clip-04 track is predicted causally. Clips alternate
//! direction (01, 03 walk -y; 02, 04 walk +y). GMR against the
//! constant-velocity baseline fitted on the same learning clips, with Alg. 2's
//! unit deletion on (the paper) and off, and against the same GMR fitted in
//! one batch (k-means++ and batch EM over all learning tracks).

use coworker::cell::{ArmParams, Cell, CellParams, PredictorParams, WorkingPositionParams};
use coworker::io::recording::{read_worker, ReadOptions};
use coworker::predict::baselines::{Anchor, KalmanCv, WindowCv};
use coworker::predict::gmr::{GmrFrame, RolloutMode};
use coworker::predict::model::{
    evaluate, learn_batch, learn_sequence, Accuracy, Calibrated, ConstantVelocity, Forecaster,
    GmrForecaster, LearnSettings, Learner, Metrics, Predictor, BATCH_FOLDS, CALIBRATION_WINDOW,
};
use coworker::predict::robust::RobustParams;
use coworker::track::{prepare, Resampled};
use std::path::Path;

/// A cell for the lab floor: Start and Goal areas from the first clip; the arm
/// is irrelevant here (placed so that its reach check passes).
fn citr_cell(a: [f64; 2], b: [f64; 2], deletion: bool, frame: GmrFrame) -> Cell {
    citr_cell_d(a, b, deletion, frame, PredictorParams::default().d)
}

fn citr_cell_d(a: [f64; 2], b: [f64; 2], deletion: bool, frame: GmrFrame, d: usize) -> Cell {
    CellParams {
        working_position: vec![
            WorkingPositionParams {
                name: "Start".into(),
                position_m: a,
                delivery_offset_m: None,
            },
            WorkingPositionParams {
                name: "Goal".into(),
                position_m: b,
                delivery_offset_m: Some([0.0, 0.0]),
            },
        ],
        goal: "Goal".into(),
        arm: ArmParams {
            base_m: [(a[0] + b[0]) / 2.0 + 0.5, (a[1] + b[1]) / 2.0],
            link_lengths_m: [15.0, 15.0],
            com_distances_m: [7.5, 7.5],
            ..ArmParams::default()
        },
        predictor: PredictorParams {
            gmr_unit_deletion: deletion,
            gmr_frame: frame,
            d,
            ..PredictorParams::default()
        },
        ..CellParams::default()
    }
    .check()
    .expect("citr cell")
}

/// The velocity frame with input smoothing over `w` samples, and a ridge
/// for displacements: (1 mm per step)^2, (3.3 cm/s)^2 at 33 Hz. The cell's
/// (2 cm)^2, meant for positions, is a quarter of a whole walking step's
/// displacement squared (4 cm at 1.3 m/s) and would shrink every unit's
/// regression to its mean.
fn citr_cell_smoothed(a: [f64; 2], b: [f64; 2], w: usize) -> Cell {
    let mut p = citr_cell(a, b, false, GmrFrame::Velocity).params().clone();
    p.predictor.input_smoothing_steps = w;
    p.predictor.ridge_m2 = SMOOTHED_RIDGE_M2;
    p.check().expect("smoothed citr cell")
}

/// The velocity frame's ridge with input smoothing, m^2 per step^2.
const SMOOTHED_RIDGE_M2: f64 = 1e-6;

/// The clips, read once: learning tracks (clips 01-03 of the 8 persons, in
/// clip order), test tracks (clip 04) and the first clip's end points.
struct Clips {
    learn: Vec<Resampled>,
    tests: Vec<Resampled>,
    ends: ([f64; 2], [f64; 2]),
}

fn load_clips(root: &Path) -> Clips {
    let cell = CellParams::default().check().expect("cell");
    let opts = ReadOptions::from_cell(&cell);
    let s = &cell.params().sensor;
    let read = |c: usize, p: usize| {
        let path = root.join(format!("unidirection_no_vehicle_{c:02}/p{p}.csv"));
        read_worker(&path, &opts).expect("clip").samples
    };
    let track = |c: usize, p: usize| prepare(&read(c, p), s.dt_s, s.max_gap_periods).0;
    let first = read(1, 1);
    let (a, b) = (first[0], first[first.len() - 1]);
    Clips {
        learn: (1..=3)
            .flat_map(|c| (1..=8).map(move |p| (c, p)))
            .map(|(c, p)| track(c, p))
            .collect(),
        tests: (1..=8).map(|p| track(4, p)).collect(),
        ends: ([a.x, a.y], [b.x, b.y]),
    }
}

fn moment_matching(p: &Predictor) -> GmrForecaster {
    GmrForecaster {
        compiled: p.gmr.compile(1e-9).expect("compile"),
        mode: RolloutMode::MomentMatching,
    }
}

/// Scores each forecaster on the test tracks and prints the table.
fn score(
    title: &str,
    clips: &Clips,
    cell: &Cell,
    methods: &mut [(&'static str, &mut dyn Forecaster)],
) -> Vec<(&'static str, Metrics)> {
    let t_p = cell.params().predictor.t_p_steps;
    eprintln!("{title}");
    eprintln!(
        "| method | ADE@1s | ADE@2s | FDE@2s | median NLL | cov50@1s | cov90@1s | cov95@1s | cov95@2s |"
    );
    methods
        .iter_mut()
        .map(|(n, f)| {
            let mut acc = Accuracy::new(t_p, cell.dt_s());
            for test in &clips.tests {
                acc.merge(&evaluate(*f, test, t_p, 1));
            }
            let m = acc.metrics();
            eprintln!(
                "| {n} | {:.3} | {:.3} | {:.3} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
                m.ade_1s,
                m.ade_2s,
                m.fde_2s,
                m.median_nll,
                m.cov50_1s,
                m.cov90_1s,
                m.cov95_1s,
                m.cov95_2s
            );
            (*n, m)
        })
        .collect()
}

/// Alg. 2 track by track, with unit deletion on or off.
fn run(clips: &Clips, deletion: bool) -> Vec<(&'static str, Metrics)> {
    let cell = citr_cell(clips.ends.0, clips.ends.1, deletion, GmrFrame::Absolute);
    let t_p = cell.params().predictor.t_p_steps;
    let steps = learn_sequence(
        &clips.learn,
        &cell,
        &LearnSettings {
            init_components: 6,
            learner: Learner::Paper,
            ..LearnSettings::default()
        },
        RolloutMode::MomentMatching,
        5,
        &coworker::Quiet,
    )
    .expect("learn");
    let last = steps.last().expect("learned");
    let mdl = &last.model;
    let calibration = last.calibration.as_ref().expect("calibrated");
    let mut cv = ConstantVelocity::fit(&clips.learn.iter().collect::<Vec<_>>(), t_p);
    let mut mm = moment_matching(mdl);
    let mut paper = GmrForecaster {
        compiled: mdl.gmr.compile(1e-9).expect("compile"),
        mode: RolloutMode::Paper,
    };
    let mut cal = Calibrated::new(moment_matching(mdl), Some(calibration));
    let title = format!(
        "CITR, unit deletion {deletion}: {} GMR units after {} learning tracks; 8 test tracks",
        mdl.gmr.components.len(),
        clips.learn.len()
    );
    score(
        &title,
        clips,
        &cell,
        &mut [
            ("gmr_moment_matching", &mut mm),
            ("gmr_paper", &mut paper),
            ("constant_velocity", &mut cv),
            ("gmr_calibrated", &mut cal),
        ],
    )
}

/// The same GMR machinery fitted in one batch (k-means++ and batch EM over
/// every learning track at once) instead of trial by trial with Alg. 2;
/// calibrated on held-out learning tracks (cross-validation).
fn run_batch(clips: &Clips, components: usize, frame: GmrFrame) -> Vec<(&'static str, Metrics)> {
    run_batch_in(
        clips,
        components,
        &citr_cell(clips.ends.0, clips.ends.1, false, frame),
    )
}

fn run_batch_in(clips: &Clips, components: usize, cell: &Cell) -> Vec<(&'static str, Metrics)> {
    let frame = cell.params().predictor.gmr_frame;
    let smoothing = cell.params().predictor.input_smoothing_steps;
    let t_p = cell.params().predictor.t_p_steps;
    let settings = LearnSettings {
        init_components: components,
        ..LearnSettings::default()
    };
    // Calibration by 4-fold cross-validation over the learning tracks
    // (learn_batch: track i held out in fold i mod 4, i.e. persons p and
    // p + 4 of every clip; a fold by clip would hold out clip 02, the only
    // +y clip, and with it a whole direction).
    let fit = learn_batch(
        &clips.learn,
        cell,
        &settings,
        RolloutMode::MomentMatching,
        BATCH_FOLDS,
    )
    .expect("batch fit");
    let calibration = fit.calibration.expect("calibration");
    let refs: Vec<&Resampled> = clips.learn.iter().collect();
    let mut cv = ConstantVelocity::fit(&refs, t_p);
    let mut cvw = WindowCv::fit(&refs, t_p);
    let mut kf = KalmanCv::fit(&refs, t_p, cell.dt_s());
    eprintln!(
        "fair baselines on the learning clips: window {} samples ({:?}), Kalman q {:.3} m^2/s^3, r {:.4} m",
        cvw.window, cvw.anchor, kf.params.q, kf.params.r.sqrt()
    );
    let mut g = moment_matching(&fit.model);
    let mut cal = Calibrated::new(moment_matching(&fit.model), Some(&calibration));
    let title = format!(
        "CITR, batch EM with {components} units over {} learning tracks, {frame:?} frame, input smoothing {smoothing}; 8 test tracks",
        clips.learn.len()
    );
    score(
        &title,
        clips,
        cell,
        &mut [
            ("gmr_batch_moment_matching", &mut g),
            ("gmr_batch_calibrated", &mut cal),
            ("constant_velocity", &mut cv),
            ("cv_window", &mut cvw),
            ("kalman_cv", &mut kf),
        ],
    )
}

/// The robust online learner, clip by clip in order (all persons): the
/// model after the last learning clip on the test clips, its units, and
/// the prequential ADE at 1 s of the first and last thirds of the clips.
fn run_robust(clips: &Clips, frame: GmrFrame) -> (Vec<(&'static str, Metrics)>, usize, f64, f64) {
    run_robust_with(clips, frame, RobustParams::default())
}

fn run_robust_with(
    clips: &Clips,
    frame: GmrFrame,
    robust: RobustParams,
) -> (Vec<(&'static str, Metrics)>, usize, f64, f64) {
    let cell = citr_cell(clips.ends.0, clips.ends.1, false, frame);
    let (m, units, o) = run_robust_online(clips, &cell, robust);
    (m, units, o.thirds.0, o.thirds.1)
}

/// What [`run_robust_online`] measured besides the test-clip table.
struct Online {
    /// Prequential ADE@1 s of the first and last thirds of the clips.
    thirds: (f64, f64),
    /// The same of the fair window (40 samples) on the same tracks.
    cv_thirds: (f64, f64),
    /// Each snapshot's calibrated regions on the next trial.
    next: Metrics,
}

fn run_robust_online(
    clips: &Clips,
    cell: &Cell,
    robust: RobustParams,
) -> (Vec<(&'static str, Metrics)>, usize, Online) {
    let frame = cell.params().predictor.gmr_frame;
    let smoothing = cell.params().predictor.input_smoothing_steps;
    let steps = learn_sequence(
        &clips.learn,
        cell,
        &LearnSettings {
            init_components: 6,
            learner: Learner::Robust,
            robust,
            ..LearnSettings::default()
        },
        RolloutMode::MomentMatching,
        5,
        &coworker::Quiet,
    )
    .expect("learn");
    let last = steps.last().expect("learned");
    let mdl = &last.model;
    let units = mdl.gmr.components.len();
    let pre: Vec<f64> = steps
        .iter()
        .filter_map(|s| s.prequential.map(|p| p.ade_1s))
        .collect();
    let third = pre.len() / 3;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let (early, late) = (mean(&pre[..third]), mean(&pre[pre.len() - third..]));
    eprintln!(
        "robust learner, {frame:?} frame, input smoothing {smoothing} (window {}): units per clip {:?}; prequential ADE@1s first third {early:.3}, last third {late:.3}",
        mdl.gmr.smoothing,
        steps.iter().map(|s| s.stats.components).collect::<Vec<_>>()
    );
    // The online calibration where it is used: each snapshot's regions
    // (fitted on the trials before it) on the next trial, from the fifth on.
    let t_p = cell.params().predictor.t_p_steps;
    let mut next = Accuracy::new(t_p, cell.dt_s());
    for (i, tr) in clips.learn.iter().enumerate().skip(1 + CALIBRATION_WINDOW) {
        let prev = &steps[i - 1];
        let mut f = Calibrated::new(moment_matching(&prev.model), prev.calibration.as_ref());
        next.merge(&evaluate(&mut f, tr, t_p, 1));
    }
    let n = next.metrics();
    // The fair window's error on the same tracks and thirds (its 40
    // samples, as on the learning clips): how hard each third is.
    let mut cvw = WindowCv::new(40, Anchor::Last);
    let cv_pre: Vec<f64> = clips.learn[1..]
        .iter()
        .map(|tr| evaluate(&mut cvw, tr, t_p, 1).ade(1.0))
        .collect();
    let (cv_early, cv_late) = (
        mean(&cv_pre[..third]),
        mean(&cv_pre[cv_pre.len() - third..]),
    );
    eprintln!(
        "robust learner, {frame:?} frame, input smoothing {smoothing}: calibrated coverage 50/90/95 at 1 s on the next trial {:.2}/{:.2}/{:.2} ({} anchors); cv_window (40) prequential thirds {cv_early:.4}/{cv_late:.4}, the learner's ratio to it {:.3}/{:.3}",
        n.cov50_1s, n.cov90_1s, n.cov95_1s, n.anchors, early / cv_early, late / cv_late
    );
    let calibration = last.calibration.as_ref().expect("calibrated");
    let mut mm = moment_matching(mdl);
    let mut cal = Calibrated::new(moment_matching(mdl), Some(calibration));
    let title = format!(
        "CITR, robust online learner, {frame:?} frame, input smoothing {smoothing}: {units} GMR units after {} learning tracks; 8 test tracks",
        clips.learn.len()
    );
    (
        score(
            &title,
            clips,
            cell,
            &mut [("gmr_robust", &mut mm), ("gmr_robust_calibrated", &mut cal)],
        ),
        units,
        Online {
            thirds: (early, late),
            cv_thirds: (cv_early, cv_late),
            next: n,
        },
    )
}

#[test]
fn citr_gmr_against_constant_velocity() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/citr-p2p-uni");
    if !root.is_dir() {
        eprintln!("skipping: {} is absent", root.display());
        return;
    }
    let clips = load_clips(&root);
    let with = run(&clips, true);
    let without = run(&clips, false);
    let batch6 = run_batch(&clips, 6, GmrFrame::Absolute);
    let batch12 = run_batch(&clips, 12, GmrFrame::Absolute);
    let vel6 = run_batch(&clips, 6, GmrFrame::Velocity);
    let (robust_abs, units_abs, _, _) = run_robust(&clips, GmrFrame::Absolute);
    let (robust_vel, units_vel, early, late) = run_robust(&clips, GmrFrame::Velocity);
    // Input smoothing over the window the fair constant velocity chooses on
    // the learning clips (its rule, fixed before the test clip is seen).
    let t_p = citr_cell(clips.ends.0, clips.ends.1, false, GmrFrame::Velocity)
        .params()
        .predictor
        .t_p_steps;
    let w = WindowCv::fit(&clips.learn.iter().collect::<Vec<_>>(), t_p).window;
    let smoothed = citr_cell_smoothed(clips.ends.0, clips.ends.1, w);
    let sm6 = run_batch_in(&clips, 6, &smoothed);
    let (robust_sm, units_sm, online_sm) =
        run_robust_online(&clips, &smoothed, RobustParams::default());
    let (early_sm, late_sm) = online_sm.thirds;
    eprintln!(
        "robust against batch EM (6 units): absolute ADE 1 s {:.4} vs {:.4}, 2 s {:.4} vs {:.4} ({units_abs} units); velocity 1 s {:.4} vs {:.4}, 2 s {:.4} vs {:.4} ({units_vel} units); prequential first/last third {early:.4}/{late:.4}",
        robust_abs[0].1.ade_1s, batch6[0].1.ade_1s, robust_abs[0].1.ade_2s, batch6[0].1.ade_2s,
        robust_vel[0].1.ade_1s, vel6[0].1.ade_1s, robust_vel[0].1.ade_2s, vel6[0].1.ade_2s,
    );
    // Measured facts this test keeps (see the closing note): with the paper's
    // deletion the +y walks of clip 02 are forgotten while learning clip 03, so
    // clip 04 (+y) is predicted far worse than without deletion.
    assert!(
        with[0].1.ade_1s > 2.0 * without[0].1.ade_1s,
        "deletion forgets the other direction: {:?} vs {:?}",
        with[0].1,
        without[0].1
    );
    assert!(
        without[2].1.ade_1s < 0.5 && without[2].1.cov95_1s > 0.8,
        "the baseline is sane: {:?}",
        without[2].1
    );
    // Learned trial by trial (Alg. 2, one track per trial), the GMR loses to
    // constant velocity: unit addition fires on a large share of the samples
    // of each new person's path (1986 units without deletion).
    assert!(
        without[0].1.ade_1s > without[2].1.ade_1s,
        "{:?}",
        without[0].1
    );
    // Fitted in one batch with 6 units it beats constant velocity at 1 s and
    // 2 s, in error and in likelihood, and its cross-validated calibrated
    // 95 % ellipses do not under-cover.
    let (g, cal, cv) = (&batch6[0].1, &batch6[1].1, &batch6[2].1);
    assert!(
        g.ade_1s < cv.ade_1s && g.ade_2s < cv.ade_2s,
        "{g:?} vs {cv:?}"
    );
    assert!(cal.median_nll < cv.median_nll, "{cal:?} vs {cv:?}");
    assert!(cal.cov95_1s >= 0.9 && cal.cov95_2s >= 0.9, "{cal:?}");
    // More units fit the learning paths closer and generalise worse.
    assert!(batch12[0].1.ade_1s > g.ade_1s);
    // The calibrated regions (one split-conformal radius per level and
    // horizon, fitted by cross-validation) hold the 50 % level in the
    // absolute frame too; its 90 and 95 % regions are conservative: fold
    // models predict held-out +y walks as -y ones (docs/findings.md, Real walking), so
    // the cross-validated tail is the failures'.
    assert!((cal.cov50_1s - 0.5).abs() <= 0.05, "{cal:?}");
    // The velocity frame (displacements; translation invariant) beats the
    // absolute frame and constant velocity at 1 s and 2 s, and its
    // cross-validated regions hold the 50, 90 and 95 % levels to within
    // 0.05 at 1 s; at 2 s the 95 % region does not under-cover (it holds
    // every test point: the folds' tail is heavier than the test clip's).
    let (vg, vcal) = (&vel6[0].1, &vel6[1].1);
    assert!(
        vg.ade_1s < g.ade_1s && vg.ade_2s < g.ade_2s,
        "{vg:?} vs {g:?}"
    );
    assert!(vcal.median_nll < cv.median_nll, "{vcal:?} vs {cv:?}");
    eprintln!("velocity calibrated: {vcal:?}");
    for (got, want) in [
        (vcal.cov50_1s, 0.50),
        (vcal.cov90_1s, 0.90),
        (vcal.cov95_1s, 0.95),
    ] {
        assert!((got - want).abs() <= 0.05, "{got} vs {want}: {vcal:?}");
    }
    assert!(vcal.cov95_2s >= 0.95, "{vcal:?}");
    // The fair baselines (a least-squares window chosen on the learning
    // clips, a Kalman filter fitted by maximum likelihood) beat the
    // two-sample constant velocity at 1 s and 2 s on real walking.
    let (cvw, kf) = (&batch6[3].1, &batch6[4].1);
    for b in [cvw, kf] {
        assert!(
            b.ade_1s < cv.ade_1s && b.ade_2s < cv.ade_2s,
            "{b:?} vs {cv:?}"
        );
    }
    let best = |f: fn(&Metrics) -> f64| f(cvw).min(f(kf));
    // Measured (docs/findings.md, Fair baselines): on these clips the best
    // fair baseline beats the best GMR (batch, velocity frame) at 1 s and
    // 2 s. A learner that closes the gap must change this assertion.
    assert!(
        best(|m| m.ade_1s) < vg.ade_1s && best(|m| m.ade_2s) < vg.ade_2s,
        "{cvw:?} {kf:?} vs {vg:?}"
    );
    // The robust online learner, clip by clip (measured, docs/findings.md,
    // The robust online learner): in the velocity frame it comes to the
    // batch fit (within 10 % at 1 s and 2 s) with at most 3 times its
    // units; in the absolute frame it is far better than Alg. 2 (which
    // churns) but not the batch fit, and uses its whole budget.
    let (rv, ra) = (&robust_vel[0].1, &robust_abs[0].1);
    assert!(
        rv.ade_1s <= 1.1 * vg.ade_1s && rv.ade_2s <= 1.1 * vg.ade_2s,
        "{rv:?} vs {vg:?}"
    );
    assert!(units_vel <= 3 * 6, "{units_vel}");
    assert!(
        ra.ade_1s < 0.5 * without[0].1.ade_1s && ra.ade_1s < 0.5 * with[0].1.ade_1s,
        "{ra:?}"
    );
    assert!(units_abs <= RobustParams::default().max_units);
    // With input smoothing over the fair window's length (velocity frame),
    // the robust learner comes within 5 % of the best fair baseline at 1 s
    // and 2 s (measured: docs/findings.md, The robust online learner),
    // within 10 % of the batch fit of the same setting with at most 3 times
    // its units, and its regions calibrated on its last prequential trials
    // hold each level to within 0.05 at 1 s.
    let (rs, bs, rsc) = (&robust_sm[0].1, &sm6[0].1, &robust_sm[1].1);
    eprintln!(
        "input smoothing {w}: robust ADE 1 s {:.4} 2 s {:.4} ({units_sm} units), batch {:.4} {:.4}, best fair {:.4} {:.4}; calibrated {:.2}/{:.2}/{:.2}; prequential first/last third {early_sm:.4}/{late_sm:.4}",
        rs.ade_1s, rs.ade_2s, bs.ade_1s, bs.ade_2s, best(|m| m.ade_1s), best(|m| m.ade_2s),
        rsc.cov50_1s, rsc.cov90_1s, rsc.cov95_1s
    );
    assert!(
        rs.ade_1s <= 1.05 * best(|m| m.ade_1s) && rs.ade_2s <= 1.05 * best(|m| m.ade_2s),
        "{rs:?} vs {cvw:?} {kf:?}"
    );
    assert!(
        rs.ade_1s <= 1.1 * bs.ade_1s && rs.ade_2s <= 1.1 * bs.ade_2s,
        "{rs:?} vs {bs:?}"
    );
    assert!(units_sm <= 3 * 6, "{units_sm}");
    // The prequential error of the last third of the clips is above the
    // first third's, for the fair window too: clip 03's walks are harder to
    // predict than clip 01's (measured). Against the fair window on the
    // same tracks the learner's error falls from the first third to the
    // last, which is what learning over the clips can show here.
    let (cv_early, cv_late) = online_sm.cv_thirds;
    assert!(cv_late > cv_early, "{cv_early} {cv_late}");
    assert!(
        late_sm / cv_late < early_sm / cv_early,
        "{early_sm}/{cv_early} {late_sm}/{cv_late}"
    );
    eprintln!("online calibration on the next trial: {:?}", online_sm.next);
    // Automatic smoothing (`input_smoothing_steps = 0`): the fair window's
    // rule on the first learning track alone, as an online learner must.
    let auto = citr_cell_smoothed(clips.ends.0, clips.ends.1, 0);
    let (robust_auto, units_auto, online_auto) =
        run_robust_online(&clips, &auto, RobustParams::default());
    let ra = &robust_auto[0].1;
    eprintln!(
        "automatic input smoothing: robust ADE 1 s {:.4} 2 s {:.4} ({units_auto} units); prequential thirds {:?}",
        ra.ade_1s, ra.ade_2s, online_auto.thirds
    );
    eprintln!(
        "GMR (batch, velocity frame) against the best fair baseline: ADE 1 s {:.4} vs {:.4} m, ADE 2 s {:.4} vs {:.4} m",
        vg.ade_1s, best(|m| m.ade_1s), vg.ade_2s, best(|m| m.ade_2s)
    );
}

/// The robust learner's settings on CITR (ignored: a measurement, printed;
/// `cargo test --release --test integration citr_robust_sweep -- --ignored
/// --nocapture`).
#[test]
#[ignore = "a parameter sweep for the notes"]
fn citr_robust_sweep() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/citr-p2p-uni");
    if !root.is_dir() {
        return;
    }
    let clips = load_clips(&root);
    for frame in [GmrFrame::Absolute, GmrFrame::Velocity] {
        for (max_units, merge_nats, rho, min_support) in [
            (24, 0.05, 1.0, 40),
            (12, 0.05, 1.0, 40),
            (6, 0.05, 1.0, 40),
            (24, 0.01, 1.0, 40),
            (24, 0.2, 1.0, 40),
            (24, 0.05, 0.9, 40),
            (24, 0.05, 1.0, 20),
            (24, 0.05, 1.0, 80),
        ] {
            let p = RobustParams {
                max_units,
                merge_nats,
                rho,
                min_support,
                buffer_cap: 10 * min_support,
                ..RobustParams::default()
            };
            let (m, units, early, late) = run_robust_with(&clips, frame, p);
            eprintln!(
                "SWEEP {frame:?} max_units {max_units} merge {merge_nats} rho {rho} support {min_support}: ADE 1 s {:.4} 2 s {:.4} units {units} prequential {early:.4}/{late:.4} cov50/90/95 calibrated {:.2}/{:.2}/{:.2}",
                m[0].1.ade_1s, m[0].1.ade_2s, m[1].1.cov50_1s, m[1].1.cov90_1s, m[1].1.cov95_1s
            );
        }
    }
}

/// The velocity frame's inputs on CITR (ignored: a measurement, printed):
/// autoregression order d, ridge and input smoothing w, for the robust
/// learner clip by clip and for batch EM, on the test clip. Lists by
/// environment: `CITR_ORDERS=4 CITR_RIDGES=1e-6 CITR_SMOOTH=1,30,40,50,67
/// cargo test --release --test integration citr_input_sweep -- --ignored
/// --nocapture`.
#[test]
#[ignore = "an input sweep for the notes"]
fn citr_input_sweep() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/citr-p2p-uni");
    if !root.is_dir() {
        return;
    }
    let clips = load_clips(&root);
    let list = |k: &str, def: &str| -> Vec<f64> {
        std::env::var(k)
            .unwrap_or_else(|_| def.into())
            .split(',')
            .map(|s| {
                s.trim()
                    .parse()
                    .unwrap_or_else(|_| panic!("{k}: comma-separated numbers"))
            })
            .collect()
    };
    for d in list("CITR_ORDERS", "4") {
        for ridge in list("CITR_RIDGES", "1e-6") {
            for w in list("CITR_SMOOTH", "1,30,40,50,67") {
                let mut p = citr_cell_d(
                    clips.ends.0,
                    clips.ends.1,
                    false,
                    GmrFrame::Velocity,
                    d as usize,
                )
                .params()
                .clone();
                p.predictor.ridge_m2 = ridge;
                p.predictor.input_smoothing_steps = w as usize;
                let cell = p.check().expect("cell");
                let (r, units, o) = run_robust_online(&clips, &cell, RobustParams::default());
                let b = run_batch_in(&clips, 6, &cell);
                eprintln!(
                    "INPUT d {d} ridge {ridge:e} w {w}: robust ADE 1 s {:.4} 2 s {:.4} ({units} units), calibrated cov50/90/95 {:.2}/{:.2}/{:.2}, prequential thirds {:.4}/{:.4}; batch ADE 1 s {:.4} 2 s {:.4}",
                    r[0].1.ade_1s,
                    r[0].1.ade_2s,
                    r[1].1.cov50_1s,
                    r[1].1.cov90_1s,
                    r[1].1.cov95_1s,
                    o.thirds.0,
                    o.thirds.1,
                    b[0].1.ade_1s,
                    b[0].1.ade_2s
                );
            }
        }
    }
}
