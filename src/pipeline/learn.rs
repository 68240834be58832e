//! `coworker learn`: incremental GMM/GMR training over a participant's trials,
//! a model snapshot per trial and the prequential learning curve.

use super::files::{write_json, CurveRow, Header, LearningCurve, CURVE_FORMAT, CURVE_SCHEMA};
use super::{dataset_cell, load_cell, Lines, Outcome, Progress};
use crate::io::manifest::{parse_indices, InputRef, Manifest, Provenance, Role, Selection};
use crate::io::model_file::ModelFile;
use crate::io::recording::{read_worker, ReadOptions};
use crate::io::untrusted::out_path;
use crate::predict::gmr::RolloutMode;
use crate::predict::model::{learn_sequence, LearnSettings};
use anyhow::{Context, Result};
use std::fmt::Write as _;

/// `learn`'s parameters.
#[derive(Debug, Clone)]
pub struct Learn {
    /// Dataset directory (with manifest.toml and cell.toml).
    pub dataset: std::path::PathBuf,
    /// Participant (default: every participant, each learned separately).
    pub participant: Option<String>,
    /// Trial indices, e.g. 1-9 (default: the manifest's learning trials).
    pub trials: Option<String>,
    /// Output directory: `<out>/<participant>/model_trial_NN.json` and the learning curve.
    pub out: std::path::PathBuf,
    /// Cell file (default: the dataset's cell.toml).
    pub cell: Option<std::path::PathBuf>,
    /// Seed of the first trial's k-means++ initialisation.
    pub seed: u64,
    /// Units of the first trial's mixture.
    pub init_components: usize,
    /// The online learner after the first trial.
    pub learner: crate::predict::model::Learner,
    /// One batch-EM model of all the selected trials instead of trial by trial.
    pub batch: bool,
    /// Replace existing snapshots.
    pub force: bool,
    /// Read paths that lie outside the dataset or bag directory.
    pub allow_outside_paths: bool,
    /// Who the worker is (overrides of the cell's `[sensor]`).
    pub worker: super::WorkerFlags,
    /// Where detail lines go.
    pub lines: Lines,
}

/// Learns every selected participant: a snapshot per trial (or one batch
/// model) and the prequential learning curve.
pub fn run(a: &Learn, bar: Progress) -> Result<Outcome> {
    let (m, mpath) = Manifest::load_with(&a.dataset, super::path_policy(a.allow_outside_paths))
        .context("reading the dataset manifest")?;
    let root = mpath
        .parent()
        .map(std::path::PathBuf::from)
        .unwrap_or_default();
    let cell = a.worker.apply(load_cell(
        dataset_cell(a.cell.as_deref(), Some(&root)).as_deref(),
    )?)?;
    let indices = a
        .trials
        .as_deref()
        .map(parse_indices)
        .transpose()
        .map_err(anyhow::Error::msg)?;
    let settings = LearnSettings {
        seed: a.seed,
        init_components: a.init_components,
        learner: a.learner,
        ..LearnSettings::default()
    };
    let participants = match &a.participant {
        Some(p) => vec![p.clone()],
        None => m.participants(),
    };
    let (s, mut opts) = (&cell.params().sensor, ReadOptions::from_cell(&cell));
    opts.paths = super::path_policy(a.allow_outside_paths);
    opts.window = a.worker.window()?;
    let mut warned = false;
    for p in participants {
        let sel = Selection {
            participant: Some(p.clone()),
            indices: indices.clone(),
        };
        let trials: Vec<_> = m
            .select(&sel, &mpath)?
            .into_iter()
            .filter(|t| indices.is_some() || t.role == Role::Learn)
            .collect();
        let mut tracks = Vec::new();
        for t in &trials {
            let path = root.join(&t.path);
            let w = read_worker(&path, &opts)
                .with_context(|| format!("reading trial {} of participant {p}", t.index))?;
            let (r, issues) = w.prepare(s.dt_s, s.max_gap_periods);
            for i in issues.iter().filter(|i| i.is_warning()) {
                warned = true;
                a.lines
                    .err(&format!("warning: {}: {}", path.display(), i.message));
            }
            tracks.push(r);
        }
        if a.batch {
            warned |= learn_batch(a, &cell, &settings, &root, &p, &trials, &tracks)?;
            continue;
        }
        let steps = learn_sequence(
            &tracks,
            &cell,
            &settings,
            RolloutMode::MomentMatching,
            5,
            bar,
        )
        .map_err(|e| match e {
            crate::predict::model::ModelError::Track { index, source } => {
                let t = trials[index];
                anyhow::anyhow!(
                    "{}: learning trial {} of participant {p}: {source}",
                    root.join(&t.path).display(),
                    t.index
                )
            }
            e => e.into(),
        })?;
        bar.finish();
        let dir = out_path(&a.out, &[&p])?;
        let mut csv = String::from("participant,trial,k,components,added,deleted,eta,joint_samples,prequential_joint_ll,prequential_ade_1s_m,prequential_ade_2s_m,prequential_median_nll,prequential_coverage95_1s\n");
        let mut seen = Vec::new();
        let mut curve_json = Vec::new();
        let mut inputs = Vec::new();
        // The snapshot before the first trial: the untrained system the
        // paper's first learning trial ran on (the cell's working positions,
        // no GMR units; `simulate` forecasts with it by standing still).
        let untrained = crate::predict::model::Predictor::untrained(&cell)?;
        ModelFile::new(
            &cell,
            &untrained,
            &p,
            Vec::new(),
            Provenance {
                command: "coworker learn".into(),
                seed: Some(a.seed),
                inputs: Vec::new(),
                parameters: toml::Table::new(),
            },
            settings,
            crate::predict::model::LearnStats::default(),
            None,
        )
        .write(&dir.join("model_trial_00.json"), a.force)?;
        for (t, st) in trials.iter().zip(&steps) {
            seen.push(t.path.clone());
            let rec = root.join(&t.path);
            inputs.push(InputRef {
                path: t.path.clone(),
                ..InputRef::of(&rec).with_context(|| format!("hashing {}", rec.display()))?
            });
            let prov = Provenance {
                command: "coworker learn".into(),
                seed: Some(a.seed),
                inputs: inputs.clone(),
                parameters: toml::Table::new(),
            };
            let file = ModelFile::new(
                &cell,
                &st.model,
                &p,
                seen.clone(),
                prov,
                settings,
                st.stats,
                st.calibration.clone(),
            );
            file.write(
                &dir.join(format!("model_trial_{:02}.json", t.index)),
                a.force,
            )?;
            let q = st.prequential;
            curve_json.push(CurveRow {
                trial: t.index,
                k: st.model.k,
                components: st.stats.components,
                added: st.stats.added,
                deleted: st.stats.deleted,
                eta: st.stats.eta,
                joint_samples: st.stats.joint_samples,
                prequential_joint_ll: q.map(|q| q.joint_log_likelihood),
                prequential_ade_1s_m: q.map(|q| q.ade_1s),
                prequential_ade_2s_m: q.map(|q| q.ade_2s),
                prequential_median_nll: q.map(|q| q.median_nll),
                prequential_coverage95_1s: q.map(|q| q.coverage95_1s),
            });
            let f = |v: Option<f64>| v.map(|x| format!("{x:.6}")).unwrap_or_default();
            let _ = writeln!(
                csv,
                "{p},{},{},{},{},{},{:.6},{},{},{},{},{},{}",
                t.index,
                st.model.k,
                st.stats.components,
                st.stats.added,
                st.stats.deleted,
                st.stats.eta,
                st.stats.joint_samples,
                f(q.map(|q| q.joint_log_likelihood)),
                f(q.map(|q| q.ade_1s)),
                f(q.map(|q| q.ade_2s)),
                f(q.map(|q| q.median_nll)),
                f(q.map(|q| q.coverage95_1s))
            );
        }
        let curve = dir.join("learning_curve.csv");
        crate::io::atomic::write_file(&curve, csv.as_bytes())
            .with_context(|| format!("writing {}", curve.display()))?;
        // The same curve as a versioned file (what `report` reads).
        write_json(
            &dir.join("learning_curve.json"),
            &LearningCurve {
                header: Header::new(CURVE_FORMAT, CURVE_SCHEMA),
                participant: p.clone(),
                learner: settings.learner,
                rows: curve_json,
            },
        )?;
        a.lines.out(csv.trim_end());
    }
    Ok(Outcome::from_warned(warned))
}

/// `learn --batch` for one participant: one model of all `tracks`, written as
/// `model_batch.json`. Returns whether it warned.
fn learn_batch(
    a: &Learn,
    cell: &crate::cell::Cell,
    settings: &LearnSettings,
    root: &std::path::Path,
    p: &str,
    trials: &[&crate::io::manifest::Trial],
    tracks: &[crate::track::Resampled],
) -> Result<bool> {
    use crate::predict::model::BATCH_FOLDS;
    let fit = crate::predict::model::learn_batch(
        tracks,
        cell,
        settings,
        RolloutMode::MomentMatching,
        BATCH_FOLDS,
    )
    .with_context(|| {
        format!(
            "learning participant {p}'s {} trials in one batch",
            trials.len()
        )
    })?;
    let mut inputs = Vec::new();
    for t in trials {
        let rec = root.join(&t.path);
        inputs.push(InputRef {
            path: t.path.clone(),
            ..InputRef::of(&rec).with_context(|| format!("hashing {}", rec.display()))?
        });
    }
    let mut parameters = toml::Table::new();
    parameters.insert("batch".into(), toml::Value::Boolean(true));
    parameters.insert(
        "calibration_folds".into(),
        toml::Value::Integer(BATCH_FOLDS as i64),
    );
    let prov = Provenance {
        command: "coworker learn --batch".into(),
        seed: Some(a.seed),
        inputs,
        parameters,
    };
    let file = ModelFile::new(
        cell,
        &fit.model,
        p,
        trials.iter().map(|t| t.path.clone()).collect(),
        prov,
        *settings,
        fit.stats,
        fit.calibration.clone(),
    );
    let path = out_path(&a.out, &[p, "model_batch.json"])?;
    file.write(&path, a.force)?;
    a.lines.out(&format!(
        "{p}: one model of {} trials ({} joint samples, {} units), calibration {} -> {}",
        trials.len(),
        fit.stats.joint_samples,
        fit.stats.components,
        if fit.calibration.is_some() {
            format!("by {BATCH_FOLDS}-fold cross-validation")
        } else {
            format!("none (fewer than {BATCH_FOLDS} trials)")
        },
        path.display()
    ));
    // Without a calibration the model is usable but `predict --mode
    // calibrated` falls back to scale 1: a warning.
    if fit.calibration.is_none() {
        a.lines.err(&format!(
            "warning: {}: no calibration (fewer than {BATCH_FOLDS} trials)",
            path.display()
        ));
    }
    Ok(fit.calibration.is_none())
}
