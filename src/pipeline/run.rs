//! `coworker run`: the whole chain from a dataset's manifest - learn per
//! participant, predict on the held-back trials, simulate (the learning
//! trials with the snapshot before each, the test trials in predicted- and
//! constant-variance modes, the w sweep), then report. Each stage writes its
//! versioned files under the run directory, so any stage can be rerun alone.

use super::files::{write_json, Header, ModelRef, RunDoc, Stages, RUN_FORMAT, RUN_SCHEMA};
use super::learn::Learn;
use super::predict::Predict;
use super::report::{Report, ReportSummary};
use super::simulate::Simulate;
use super::{dataset_cell, report, simulate, Lines, Mode, ModelRun, Outcome, Progress, SigmaConst};
use crate::io::manifest::{InputRef, Label, Manifest, Role};
use crate::io::untrusted::out_path;
use crate::plan::Avoidance;
use crate::Quiet;
use anyhow::{bail, Context, Result};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// `run`'s parameters.
#[derive(Debug, Clone)]
pub struct Run {
    /// Dataset directory (with manifest.toml and cell.toml).
    pub dataset: PathBuf,
    /// Run directory (default: reports/<dataset directory name>).
    pub out: Option<PathBuf>,
    /// Cell file (default: the dataset's cell.toml).
    pub cell: Option<PathBuf>,
    /// Seed of the learning stage.
    pub seed: u64,
    /// Weights w of the sweep besides the cell's (comma-separated).
    pub sweep: String,
    /// Use `out` even if it is not a run directory.
    pub force: bool,
    /// Also echo every stage's detail lines to stderr (they are always in run.log).
    pub verbose: bool,
    /// Read paths that lie outside the dataset or bag directory.
    pub allow_outside_paths: bool,
    /// Who the worker is (overrides of the cell's `[sensor]`).
    pub worker: super::WorkerFlags,
}

/// What a finished run tells its user.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// The run directory.
    pub dir: PathBuf,
    /// Its `run.log`, every stage's detail lines.
    pub log: PathBuf,
    /// The report's verdict and tables.
    pub report: ReportSummary,
    /// Whether any stage warned.
    pub outcome: Outcome,
}

/// The whole chain into the run directory; `obs` sees the stages and the
/// simulations.
pub fn run(a: &Run, obs: Progress) -> Result<RunSummary> {
    let (m, mpath) = Manifest::load_with(&a.dataset, super::path_policy(a.allow_outside_paths))
        .context("reading the dataset manifest")?;
    let root = mpath.parent().map(PathBuf::from).unwrap_or_default();
    let name = root
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dataset".into());
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| Path::new("reports").join(&name));
    // The run directory belongs to `run`: a previous run there is replaced;
    // anything else is refused so no user file is overwritten.
    if out.exists() {
        let non_empty = std::fs::read_dir(&out)
            .with_context(|| format!("reading {}", out.display()))?
            .next()
            .is_some();
        if non_empty && !out.join("run.json").is_file() && !a.force {
            bail!(
                "{} exists and is not a coworker run directory (no run.json); choose another --out or pass --force",
                out.display()
            );
        }
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let cell_path = dataset_cell(a.cell.as_deref(), Some(&root))
        .context("the dataset has no cell.toml; pass --cell")?;
    let cell = a.worker.apply(super::load_cell(Some(&cell_path))?)?;
    // The run keeps a copy of its cell, so the report does not depend on the dataset staying put.
    let cell_bytes =
        std::fs::read(&cell_path).with_context(|| format!("reading {}", cell_path.display()))?;
    crate::io::atomic::write_file(&out.join("cell.toml"), &cell_bytes)
        .with_context(|| format!("writing {}", out.join("cell.toml").display()))?;
    let cell_w = cell.params().planner.w;
    let sweep: Vec<f64> = parse_ws(&a.sweep)?
        .into_iter()
        .filter(|w| *w != cell_w)
        .collect();
    let mut warned = false;
    let mut note = |o: Outcome| warned |= o == Outcome::Warnings;
    // Every stage's detail lines go to run.log (and stderr with -v); the
    // terminal shows the stages and the summary.
    let log_path = out.join("run.log");
    let lines = Lines::to_log(&log_path, a.verbose)?;
    let stage = |what: &str| {
        lines.out(&format!("== {what}"));
        if !a.verbose {
            obs.stage(what);
        }
    };

    stage("learn");
    note(super::learn::run(
        &Learn {
            dataset: a.dataset.clone(),
            participant: None,
            trials: None,
            out: out.join("models"),
            cell: Some(cell_path.clone()),
            seed: a.seed,
            init_components: 12,
            learner: Default::default(),
            batch: false,
            force: true,
            allow_outside_paths: a.allow_outside_paths,
            worker: a.worker.clone(),
            lines: lines.clone(),
        },
        &Quiet,
    )?);
    let participants = m.participants();
    let mut sims = Vec::new();
    let mut predicts = Vec::new();
    let mut model_refs = Vec::new();
    for p in &participants {
        let mut learn: Vec<_> = m
            .trials
            .iter()
            .filter(|t| &t.participant == p && t.role == Role::Learn)
            .collect();
        learn.sort_by_key(|t| t.index);
        let Some(last) = learn.last() else {
            bail!(
                "participant {p} has no learning trials in {}",
                mpath.display()
            );
        };
        let models_dir = out_path(&out, &["models", p])?;
        let snap = |i: u32| models_dir.join(format!("model_trial_{i:02}.json"));
        let last_ref = InputRef::of(&snap(last.index))?;
        model_refs.push(ModelRef {
            participant: p.clone(),
            snapshot: InputRef {
                path: format!("models/{p}/model_trial_{:02}.json", last.index),
                ..last_ref
            },
            trials_learned: learn.iter().map(|t| t.path.clone()).collect(),
        });
        let model = |path: PathBuf, trials: Option<String>| ModelRun {
            model: path,
            dataset: a.dataset.clone(),
            trials,
            cell: Some(cell_path.clone()),
            allow_outside_paths: a.allow_outside_paths,
            worker: a.worker.clone(),
            lines: lines.clone(),
        };
        predicts.push(Predict {
            run: model(snap(last.index), None),
            out: out_path(&out, &["predict", p])?,
            mode: Mode::MomentMatching,
            table_stride: 10,
        });
        let sim_dir = out_path(&out, &["sim", p])?;
        let sim =
            |run: ModelRun, dir: String, avoidance: Vec<Avoidance>, w: Option<String>| Simulate {
                run,
                out: sim_dir.join(dir),
                avoidance,
                w,
                mode: Mode::Adaptive,
                link_points: 0,
                no_basin_guard: false,
                decimate: 10,
                safe_stop: false,
                viz: false,
                record_hz: None,
                learn_online: false,
                separation_m: None,
                sigma_const_m: None,
                guard_every: 5,
                timings: false,
                force: true,
            };
        // Learning trials 2.. (and the regular test trial): each with the
        // snapshot learned before it, as the system would have run then.
        let mut regular: Vec<_> = m
            .trials
            .iter()
            .filter(|t| &t.participant == p && t.label == Label::Regular)
            .collect();
        regular.sort_by_key(|t| t.index);
        // The first learning trial on the untrained system (the snapshot
        // before any trial), as the paper's first trial ran.
        if let Some(first) = regular.first().filter(|t| t.role == Role::Learn) {
            sims.push(sim(
                model(snap(0), Some(first.index.to_string())),
                format!("learning/trial_{:02}", first.index),
                vec![Avoidance::Predicted],
                None,
            ));
        }
        for w in regular.windows(2) {
            let (prev, t) = (w[0], w[1]);
            let before = if t.role == Role::Learn {
                prev.index
            } else {
                last.index
            };
            sims.push(sim(
                model(snap(before), Some(t.index.to_string())),
                format!("learning/trial_{:02}", t.index),
                vec![Avoidance::Predicted],
                None,
            ));
        }
        let mut test = sim(
            model(snap(last.index), None),
            "test".into(),
            vec![Avoidance::Predicted, Avoidance::ConstantVariance],
            None,
        );
        test.viz = true;
        sims.push(test);
        // The constant-variance baseline again with Sigma_const matched to
        // the predictor's own regular-case variance (the paper's rule).
        let mut matched = sim(
            model(snap(last.index), None),
            "test-matched".into(),
            vec![Avoidance::ConstantVariance],
            None,
        );
        matched.sigma_const_m = Some(SigmaConst::Matched);
        sims.push(matched);
        let mut ss = sim(
            model(snap(last.index), None),
            "safe-stop".into(),
            vec![Avoidance::Predicted],
            None,
        );
        ss.safe_stop = true;
        sims.push(ss);
        // Beyond the paper: the separation constraint and link points, against the soft cost.
        let mut sep = sim(
            model(snap(last.index), None),
            "separation".into(),
            vec![Avoidance::Predicted],
            None,
        );
        sep.separation_m = Some(cell.params().task.min_separation_m);
        sims.push(sep);
        let mut lp = sim(
            model(snap(last.index), None),
            "link-points".into(),
            vec![Avoidance::Predicted],
            None,
        );
        lp.link_points = 2;
        sims.push(lp);
        if !sweep.is_empty() {
            sims.push(sim(
                model(snap(last.index), None),
                "sweep".into(),
                vec![Avoidance::Predicted],
                Some(
                    sweep
                        .iter()
                        .map(|w| w.to_string())
                        .collect::<Vec<_>>()
                        .join(","),
                ),
            ));
        }
    }
    stage("predict");
    for pa in predicts {
        note(super::predict::run(&pa)?);
    }
    stage(&format!("simulate ({} runs in parallel)", sims.len()));
    let (total, done) = (sims.len() as u64, std::sync::atomic::AtomicU64::new(0));
    let outcomes: Vec<Result<Outcome>> = sims
        .into_par_iter()
        .map(|s| {
            let o = simulate::run(&s, &Quiet);
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            obs.progress(n, total, "simulate");
            o
        })
        .collect();
    obs.finish();
    for o in outcomes {
        note(o?);
    }
    let doc = RunDoc {
        header: Header::new(RUN_FORMAT, RUN_SCHEMA),
        command: "coworker run".into(),
        dataset: a.dataset.to_string_lossy().into_owned(),
        manifest: InputRef::of(&mpath)?,
        cell: InputRef {
            path: cell_path.to_string_lossy().into_owned(),
            ..InputRef::of(&cell_path)?
        },
        seed: a.seed,
        w: cell_w,
        sweep,
        participants,
        models: model_refs,
        parameters: cell.params().clone(),
        stages: Stages {
            learn: "models".into(),
            predict: "predict".into(),
            simulate: "sim".into(),
            report: "report".into(),
        },
    };
    write_json(&out.join("run.json"), &doc)?;
    stage("report");
    let summary = report::run(&Report {
        run_dir: out.clone(),
        out: None,
        compare: None,
        lines: lines.clone(),
    })?;
    note(summary.outcome);
    Ok(RunSummary {
        dir: out,
        log: log_path,
        report: summary,
        outcome: Outcome::from_warned(warned),
    })
}

/// Parses a comma-separated list of weights >= 0.
pub fn parse_ws(list: &str) -> Result<Vec<f64>> {
    list.split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .ok()
                .filter(|w| w.is_finite() && *w >= 0.0)
                .with_context(|| format!("{s:?} is not a weight >= 0"))
        })
        .collect()
}
