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
use coworker::predict::gmr::RolloutMode;
use coworker::predict::model::{
    evaluate, learn_batch, learn_sequence, Accuracy, Calibrated, ConstantVelocity, GmrForecaster,
    LearnSettings, Metrics, Predictor, BATCH_FOLDS,
};
use coworker::track::{prepare, Resampled};
use std::path::{Path, PathBuf};

/// A cell for the lab floor: Start and Goal areas from the first clip; the arm
/// is irrelevant here (placed so that its reach check passes).
fn citr_cell(a: [f64; 2], b: [f64; 2], deletion: bool) -> Cell {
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
            ..PredictorParams::default()
        },
        ..CellParams::default()
    }
    .check()
    .expect("citr cell")
}

fn run(root: &Path, deletion: bool) -> Vec<(&'static str, Metrics)> {
    let clip = |c: usize, p: usize| -> PathBuf {
        root.join(format!("unidirection_no_vehicle_{c:02}/p{p}.csv"))
    };
    let opts = ReadOptions::from_cell(&CellParams::default().check().expect("cell"));
    let first = read_worker(&clip(1, 1), &opts).expect("clip").samples;
    let (a, b) = (first[0], first[first.len() - 1]);
    let cell = citr_cell([a.x, a.y], [b.x, b.y], deletion);
    let s = &cell.params().sensor;
    let t_p = cell.params().predictor.t_p_steps;
    let load = |c: usize, p: usize| -> Resampled {
        let w = read_worker(&clip(c, p), &opts).expect("clip");
        prepare(&w.samples, s.dt_s, s.max_gap_periods).0
    };
    let learn: Vec<Resampled> = (1..=3)
        .flat_map(|c| (1..=8).map(move |p| (c, p)))
        .map(|(c, p)| load(c, p))
        .collect();
    let tests: Vec<Resampled> = (1..=8).map(|p| load(4, p)).collect();
    let steps = learn_sequence(
        &learn,
        &cell,
        &LearnSettings {
            init_components: 6,
            ..LearnSettings::default()
        },
        RolloutMode::MomentMatching,
        5,
        &coworker::Quiet,
    )
    .expect("learn");
    let last = steps.last().expect("learned");
    let mdl = last.model.clone();
    let scale = last.calibration.as_ref().expect("calibrated").scale.clone();
    let mut cv = ConstantVelocity::fit(&learn.iter().collect::<Vec<_>>(), t_p);
    let mut mm = GmrForecaster {
        compiled: mdl.gmr.compile(1e-9).expect("compile"),
        mode: RolloutMode::MomentMatching,
    };
    let mut paper = GmrForecaster {
        compiled: mdl.gmr.compile(1e-9).expect("compile"),
        mode: RolloutMode::Paper,
    };
    let mut cal = Calibrated {
        inner: GmrForecaster {
            compiled: mdl.gmr.compile(1e-9).expect("compile"),
            mode: RolloutMode::MomentMatching,
        },
        scale,
    };
    let mut tot: Vec<(&'static str, Accuracy)> = [
        "gmr_moment_matching",
        "gmr_paper",
        "constant_velocity",
        "gmr_calibrated",
    ]
    .iter()
    .map(|n| (*n, Accuracy::new(t_p, s.dt_s)))
    .collect();
    for test in &tests {
        tot[0].1.merge(&evaluate(&mut mm, test, t_p, 1));
        tot[1].1.merge(&evaluate(&mut paper, test, t_p, 1));
        tot[2].1.merge(&evaluate(&mut cv, test, t_p, 1));
        tot[3].1.merge(&evaluate(&mut cal, test, t_p, 1));
    }
    eprintln!(
        "CITR, unit deletion {deletion}: {} GMR units after {} learning tracks; 8 test tracks",
        mdl.gmr.components.len(),
        learn.len()
    );
    eprintln!(
        "| method | ADE@1s | ADE@2s | FDE@2s | median NLL | cov50@1s | cov95@1s | cov95@2s |"
    );
    tot.iter()
        .map(|(n, a)| {
            let m = a.metrics();
            eprintln!(
                "| {n} | {:.3} | {:.3} | {:.3} | {:.2} | {:.2} | {:.2} | {:.2} |",
                m.ade_1s, m.ade_2s, m.fde_2s, m.median_nll, m.cov50_1s, m.cov95_1s, m.cov95_2s
            );
            (*n, m)
        })
        .collect()
}

/// The same GMR machinery fitted in one batch (k-means++ and batch EM over
/// every learning track at once) instead of trial by trial with Alg. 2;
/// calibrated on held-out learning tracks (cross-validation).
fn run_batch(root: &Path, components: usize) -> Vec<(&'static str, Metrics)> {
    let clip = |c: usize, p: usize| -> PathBuf {
        root.join(format!("unidirection_no_vehicle_{c:02}/p{p}.csv"))
    };
    let opts = ReadOptions::from_cell(&CellParams::default().check().expect("cell"));
    let first = read_worker(&clip(1, 1), &opts).expect("clip").samples;
    let (a, b) = (first[0], first[first.len() - 1]);
    let cell = citr_cell([a.x, a.y], [b.x, b.y], false);
    let s = &cell.params().sensor;
    let t_p = cell.params().predictor.t_p_steps;
    let load = |c: usize, p: usize| -> Resampled {
        let w = read_worker(&clip(c, p), &opts).expect("clip");
        prepare(&w.samples, s.dt_s, s.max_gap_periods).0
    };
    let clips = |cs: &[usize]| -> Vec<Resampled> {
        cs.iter()
            .flat_map(|&c| (1..=8).map(move |p| (c, p)))
            .map(|(c, p)| load(c, p))
            .collect()
    };
    let settings = LearnSettings {
        init_components: components,
        ..LearnSettings::default()
    };
    let mm = |p: &Predictor| GmrForecaster {
        compiled: p.gmr.compile(1e-9).expect("compile"),
        mode: RolloutMode::MomentMatching,
    };
    // Calibration by 4-fold cross-validation over the learning tracks
    // (learn_batch: track i held out in fold i mod 4, i.e. persons p and
    // p + 4 of every clip; a fold by clip would hold out clip 02, the only
    // +y clip, and with it a whole direction).
    let learn = clips(&[1, 2, 3]);
    let fit = learn_batch(
        &learn,
        &cell,
        &settings,
        RolloutMode::MomentMatching,
        BATCH_FOLDS,
    )
    .expect("batch fit");
    let scale = fit.calibration.expect("calibration").scale;
    let model = fit.model;
    let tests = clips(&[4]);
    let mut cv = ConstantVelocity::fit(&learn.iter().collect::<Vec<_>>(), t_p);
    let mut g = mm(&model);
    let mut cal = Calibrated {
        inner: mm(&model),
        scale,
    };
    let mut tot: Vec<(&'static str, Accuracy)> = [
        "gmr_batch_moment_matching",
        "gmr_batch_calibrated",
        "constant_velocity",
    ]
    .iter()
    .map(|n| (*n, Accuracy::new(t_p, s.dt_s)))
    .collect();
    for test in &tests {
        tot[0].1.merge(&evaluate(&mut g, test, t_p, 1));
        tot[1].1.merge(&evaluate(&mut cal, test, t_p, 1));
        tot[2].1.merge(&evaluate(&mut cv, test, t_p, 1));
    }
    eprintln!(
        "CITR, batch EM with {components} units over {} learning tracks; 8 test tracks",
        learn.len()
    );
    eprintln!(
        "| method | ADE@1s | ADE@2s | FDE@2s | median NLL | cov50@1s | cov95@1s | cov95@2s |"
    );
    tot.iter()
        .map(|(n, a)| {
            let m = a.metrics();
            eprintln!(
                "| {n} | {:.3} | {:.3} | {:.3} | {:.2} | {:.2} | {:.2} | {:.2} |",
                m.ade_1s, m.ade_2s, m.fde_2s, m.median_nll, m.cov50_1s, m.cov95_1s, m.cov95_2s
            );
            (*n, m)
        })
        .collect()
}

#[test]
fn citr_gmr_against_constant_velocity() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/citr-p2p-uni");
    if !root.is_dir() {
        eprintln!("skipping: {} is absent", root.display());
        return;
    }
    let with = run(&root, true);
    let without = run(&root, false);
    let batch6 = run_batch(&root, 6);
    let batch12 = run_batch(&root, 12);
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
}
