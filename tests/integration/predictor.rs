//! The predictor on the shipped dataset, learned causally per participant:
//! held-out accuracy of both rollout modes against the constant-velocity
//! baseline, calibration, and the abnormality score of irregular trials.

use coworker::cell::Cell;
use coworker::gauss::chi2_threshold;
use coworker::io::cell_file;
use coworker::io::manifest::{Label, Manifest, Role};
use coworker::io::recording::{read_worker, ReadOptions};
use coworker::predict::gmr::RolloutMode;
use coworker::predict::model::{
    abnormality, evaluate, ConstantVelocity, GmrForecaster, LearnSettings, Predictor,
};
use coworker::track::{prepare, Resampled};
use std::path::Path;

fn load(cell: &Cell, root: &Path, rel: &str) -> Resampled {
    let s = &cell.params().sensor;
    let w = read_worker(&root.join(rel), &ReadOptions::from_cell(cell)).expect("read");
    prepare(&w.samples, s.dt_s, s.max_gap_periods).0
}

#[test]
fn shipped_dataset_accuracy_calibration_and_abnormality() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/paper-cell");
    let cell = cell_file::load(&root.join("cell.toml")).expect("cell");
    let (m, _) = Manifest::load(&root).expect("manifest");
    let t_p = cell.params().predictor.t_p_steps;
    let thr = chi2_threshold(2, cell.params().predictor.alpha).expect("threshold");
    let (mut reg_scores, mut irr_scores) = (Vec::new(), Vec::new());
    for participant in m.participants() {
        let trials: Vec<_> = m
            .trials
            .iter()
            .filter(|t| t.participant == participant)
            .collect();
        let learn: Vec<Resampled> = trials
            .iter()
            .filter(|t| t.role == Role::Learn)
            .map(|t| load(&cell, &root, &t.path))
            .collect();
        let test_trial = trials
            .iter()
            .find(|t| t.role == Role::Test && t.label == Label::Regular)
            .expect("test trial");
        let test = load(&cell, &root, &test_trial.path);
        let mut model: Option<Predictor> = None;
        let mut held = Vec::new();
        for tr in &learn {
            let (next, _) = Predictor::learn(model.take(), tr, &cell, &LearnSettings::default())
                .expect("learn");
            let mut f = GmrForecaster {
                compiled: next.gmr.compile(1e-9).expect("compile"),
                mode: RolloutMode::MomentMatching,
            };
            held.push(evaluate(&mut f, &test, t_p, 3).ade(1.0));
            model = Some(next);
        }
        let mdl = model.expect("model");
        let refs: Vec<&Resampled> = learn.iter().collect();
        let cv = evaluate(&mut ConstantVelocity::fit(&refs, t_p), &test, t_p, 3);
        let mut paper = GmrForecaster {
            compiled: mdl.gmr.compile(1e-9).expect("compile"),
            mode: RolloutMode::Paper,
        };
        let mut mm = GmrForecaster {
            compiled: mdl.gmr.compile(1e-9).expect("compile"),
            mode: RolloutMode::MomentMatching,
        };
        let (pa, ma) = (
            evaluate(&mut paper, &test, t_p, 3),
            evaluate(&mut mm, &test, t_p, 3),
        );
        eprintln!(
            "{participant}: units {} | ADE@1s/2s GMR {:.3}/{:.3} CV {:.3}/{:.3} | cov95@1s paper {:.2} mm {:.2} CV {:.2} | held-out ADE@1s by trial {held:.3?}",
            mdl.gmr.components.len(), ma.ade(1.0), ma.ade(2.0), cv.ade(1.0), cv.ade(2.0),
            pa.coverage(2, 1.0), ma.coverage(2, 1.0), cv.coverage(2, 1.0)
        );
        assert!(
            ma.ade(1.0) < 0.6 * cv.ade(1.0) && ma.ade(2.0) < 0.6 * cv.ade(2.0),
            "{participant}: GMR beats constant velocity"
        );
        assert!(
            ma.coverage(2, 1.0) >= pa.coverage(2, 1.0) - 0.01,
            "{participant}: moment matching no worse calibrated"
        );
        assert!(
            held[held.len() - 1] <= held[0] + 0.01,
            "{participant}: more trials never make the model worse: {held:?}"
        );
        // Abnormality (h = 1): fraction of steps above the threshold, held-out trials only.
        let reg = abnormality(&mut mm, &test, 1, thr);
        reg_scores.push(reg.fraction_above());
        for t in trials.iter().filter(|t| t.label == Label::Irregular) {
            let a = abnormality(&mut mm, &load(&cell, &root, &t.path), 1, thr);
            eprintln!(
                "  {} {:?}: mean D2 {:.2} frac>thr {:.3} (regular {:.2} {:.3})",
                t.path,
                t.pattern,
                a.mean(),
                a.fraction_above(),
                reg.mean(),
                reg.fraction_above()
            );
            irr_scores.push(a.fraction_above());
        }
    }
    // ROC AUC of the score, irregular (positive) against regular held-out trials.
    let pairs = (reg_scores.len() * irr_scores.len()) as f64;
    let wins: f64 = irr_scores
        .iter()
        .map(|i| {
            reg_scores
                .iter()
                .map(|r| {
                    if i > r {
                        1.0
                    } else if i == r {
                        0.5
                    } else {
                        0.0
                    }
                })
                .sum::<f64>()
        })
        .sum();
    let auc = wins / pairs;
    eprintln!(
        "abnormality ROC AUC (h = 1, fraction above a_th): {auc:.3} over {} irregular x {} regular",
        irr_scores.len(),
        reg_scores.len()
    );
    assert!(
        auc >= 0.9,
        "abnormality must rank irregular trials above regular ones: AUC {auc}"
    );
}
