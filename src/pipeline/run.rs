//! `coworker run`: the whole chain from a dataset's manifest - learn per
//! participant, predict on the held-back trials, simulate (the learning
//! trials with the snapshot before each, the test trials in predicted- and
//! constant-variance modes, the w sweep), then report. Each stage writes its
//! versioned files under the run directory, so any stage can be rerun alone.

use super::files::{write_json, Header, ModelRef, RunDoc, Stages, RUN_FORMAT, RUN_SCHEMA};
use super::learn::Learn;
use super::predict::Predict;
use super::report::{Report, ReportSummary};
use super::shard::{
    key_of, partition, shard_docs, short, Lock, ShardDoc, ShardSpec, Stages as Marks, SHARD_FORMAT,
    SHARD_SCHEMA,
};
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
    /// The online learner after each participant's first trial.
    pub learner: crate::predict::model::Learner,
    /// Weights w of the sweep besides the cell's (comma-separated).
    pub sweep: String,
    /// Recompute every stage (and use `out` even if it is not a run
    /// directory, or holds another run's shards).
    pub force: bool,
    /// Also echo every stage's detail lines to stderr (they are always in run.log).
    pub verbose: bool,
    /// Read paths that lie outside the dataset or bag directory.
    pub allow_outside_paths: bool,
    /// Who the worker is (overrides of the cell's `[sensor]`).
    pub worker: super::WorkerFlags,
    /// This process's shard of the run ([`ShardSpec::WHOLE`]: all of it).
    pub shard: ShardSpec,
}

/// What a finished run (or shard) tells its user.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// The run directory.
    pub dir: PathBuf,
    /// Its log (`run.log`, or `logs/shard-I-of-K.log`), every stage's detail lines.
    pub log: PathBuf,
    /// The report's verdict and tables (None: a shard, which leaves the
    /// report to `coworker report`, or a run with nothing to do).
    pub report: Option<ReportSummary>,
    /// Whether any stage warned (now or when it was computed).
    pub outcome: Outcome,
    /// The shard run.
    pub shard: ShardSpec,
    /// Its participants.
    pub participants: Vec<String>,
    /// Stages computed.
    pub computed: usize,
    /// Stages skipped: their inputs, parameters and code unchanged.
    pub skipped: usize,
}

/// The files and directories a run writes (what a run of another dataset
/// or cell replaces).
const RUN_ENTRIES: [&str; 12] = [
    "models",
    "predict",
    "sim",
    "report",
    "stages",
    "shards",
    "logs",
    "deliveries",
    "prediction",
    "learning",
    "run.json",
    "run.log",
];

/// The run's identity: what makes two runs the same run.
fn run_identity(
    a: &Run,
    root: &Path,
    manifest: &InputRef,
    cell_bytes: &[u8],
    cell_w: f64,
    sweep: &[f64],
) -> String {
    let cell_sha = super::shard::sha256_hex(cell_bytes);
    key_of(&[
        "coworker.run",
        // The dataset's directory, canonical: the same dataset given as a
        // relative path on one machine and an absolute one on another is
        // the same run.
        &std::fs::canonicalize(root)
            .unwrap_or_else(|_| root.to_path_buf())
            .to_string_lossy(),
        &manifest.sha256,
        &cell_sha,
        &a.seed.to_string(),
        &format!("learner {:?}", a.learner),
        &format!("{cell_w:?} {sweep:?}"),
        &format!("{:?}", a.worker),
        &a.allow_outside_paths.to_string(),
    ])
}

/// Whether `out` holds anything from a run ([`RUN_ENTRIES`]).
fn holds_run(out: &Path) -> bool {
    RUN_ENTRIES.iter().any(|e| out.join(e).exists())
}

/// The whole chain (or this shard's part of it) into the run directory;
/// `obs` sees the stages and the simulations. Stages whose key is
/// unchanged are skipped (see [`super::shard`]).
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
    // The run directory belongs to `run`; anything else is refused so no
    // user file is overwritten.
    if out.exists() {
        // (The directory lock alone: another shard of this run has just
        // started in a new directory.)
        let non_empty = std::fs::read_dir(&out)
            .with_context(|| format!("reading {}", out.display()))?
            .filter_map(|e| e.ok())
            .any(|e| e.file_name() != ".coworker.lock");
        if non_empty && !holds_run(&out) && !a.force {
            bail!(
                "{} exists and is not a coworker run directory (no run.json, stages/ or shards/); choose another --out or pass --force",
                out.display()
            );
        }
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let cell_path = dataset_cell(a.cell.as_deref(), Some(&root))
        .context("the dataset has no cell.toml; pass --cell")?;
    let cell = a.worker.apply(super::load_cell(Some(&cell_path))?)?;
    let cell_bytes =
        std::fs::read(&cell_path).with_context(|| format!("reading {}", cell_path.display()))?;
    let cell_w = cell.params().planner.w;
    let sweep: Vec<f64> = parse_ws(&a.sweep)?
        .into_iter()
        .filter(|w| *w != cell_w)
        .collect();
    let manifest_ref = InputRef::of(&mpath)?;
    let run_id = run_identity(a, &root, &manifest_ref, &cell_bytes, cell_w, &sweep);
    let participants = m.participants();
    let counts: Vec<(String, usize)> = participants
        .iter()
        .map(|p| {
            (
                p.clone(),
                m.trials.iter().filter(|t| &t.participant == p).count(),
            )
        })
        .collect();
    let assignment = partition(&counts, a.shard.count);
    let mine = assignment[a.shard.index as usize].clone();
    let sharded = a.shard.count > 1;

    // The directory lock: held while the identity is checked and the
    // participants claimed (a shard), or for the whole run (unsharded).
    let dir_lock = Lock::take(
        &out.join(".coworker.lock"),
        std::time::Duration::from_secs(60),
    )?;
    let stages = Marks::new(&out, a.force);
    let prev_id = crate::pipeline::files::read_json::<super::shard::StageMark>(
        &out.join("stages/run.json"),
        super::shard::STAGE_FORMAT,
        super::shard::STAGE_SCHEMA,
    )
    .ok()
    .map(|m| m.key);
    let docs: Vec<ShardDoc> = shard_docs(&out)?.into_iter().map(|(_, d)| d).collect();
    let live = |d: &ShardDoc| -> Result<bool> {
        Lock::held(
            &out.join("shards")
                .join(format!("{}.lock", ShardSpec::new(d.index, d.count)?.stem())),
        )
    };
    // A previous run: its identity mark, or the run.json of a run written
    // before stage keys (a directory with only logs/, e.g. made by a job
    // scheduler for its output files, holds none).
    let previous = prev_id.is_some() || out.join("run.json").is_file() || !docs.is_empty();
    if prev_id.as_deref() != Some(run_id.as_str()) && previous {
        // Another run (another dataset, cell, seed, ...) is there.
        if sharded && !a.force {
            bail!(
                "{} holds another run ({}) than this shard's ({}, dataset {}); shards of two runs never share a directory: \
                 choose another --out, or pass --force to replace it",
                out.display(),
                prev_id.as_deref().map(short).unwrap_or("written without stage keys"),
                short(&run_id),
                a.dataset.display()
            );
        }
        for d in &docs {
            if live(d)? {
                bail!(
                    "{}: shard {} of another run is being written right now; wait for it or choose another --out",
                    out.display(),
                    d.shard
                );
            }
        }
        // Replaced, as a run of another dataset or cell always was (of
        // logs/ only the shards' logs: a scheduler's job logs stay).
        for e in RUN_ENTRIES {
            let p = out.join(e);
            if e == "logs" {
                remove_where(&p, false, &|n| {
                    n.starts_with("shard-") && n.ends_with(".log")
                })?;
            } else if p.is_dir() {
                std::fs::remove_dir_all(&p).with_context(|| format!("removing {}", p.display()))?;
            } else if p.exists() {
                std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
            }
        }
    }
    let spec = a.shard;
    let shard_lock_path = out.join("shards").join(format!("{}.lock", spec.stem()));
    let Some(_shard_lock) = Lock::try_take(&shard_lock_path)? else {
        bail!(
            "{}: shard {spec} of this run is being written by another process ({}); wait for it to finish",
            out.display(),
            std::fs::read_to_string(&shard_lock_path).unwrap_or_default().trim()
        );
    };
    for d in &docs {
        if d.run_id != run_id || (d.index == spec.index && d.count == spec.count) {
            continue;
        }
        if let Some(p) = d.participants.iter().find(|p| mine.contains(p)) {
            if live(d)? {
                bail!(
                    "{}: participant {p} is being written by shard {} right now; two shards never write one participant's partitions \
                     (the shards of one run share K: this is {spec})",
                    out.display(),
                    d.shard
                );
            }
        }
    }
    // Shard documents of this run with another K are superseded: this run
    // is now split K ways (a live one was refused above).
    for (path, d) in shard_docs(&out)? {
        if d.run_id == run_id && d.count != spec.count && !live(&d)? {
            std::fs::remove_file(&path).with_context(|| format!("removing {}", path.display()))?;
        }
    }
    stages.finish("run", &run_id, Outcome::Ok)?;
    // A process killed while writing leaves its atomic writes' temporary
    // siblings; this shard owns its participants' directories, so it
    // removes them there.
    for p in &mine {
        for d in [
            vec!["models", p.as_str()],
            vec!["predict", p],
            vec!["sim", p],
            vec!["stages", p],
        ] {
            remove_where(&out_path(&out, &d)?, true, &temporary)?;
        }
        for t in super::partitions::TABLES {
            remove_where(
                &out_path(&out, &[t, &format!("participant={p}")])?,
                true,
                &temporary,
            )?;
        }
    }
    // In shards/, which every shard writes in, only this shard's own.
    let own = format!(".{}.json.tmp-", spec.stem());
    remove_where(&out.join("shards"), false, &|n| n.starts_with(&own))?;
    // The run keeps a copy of its cell, so the report does not depend on the dataset staying put.
    crate::io::atomic::write_file(&out.join("cell.toml"), &cell_bytes)
        .with_context(|| format!("writing {}", out.join("cell.toml").display()))?;
    let shard_doc_path = out.join("shards").join(format!("{}.json", spec.stem()));
    let mut shard_doc = ShardDoc {
        header: Header::new(SHARD_FORMAT, SHARD_SCHEMA),
        run_id: run_id.clone(),
        dataset: a.dataset.to_string_lossy().into_owned(),
        shard: spec.to_string(),
        index: spec.index,
        count: spec.count,
        options: rerun_options(a),
        participants: mine.clone(),
        all_participants: participants.clone(),
        partition: assignment.clone(),
        status: "running".into(),
        outcome: None,
        computed: 0,
        skipped: 0,
        run: None,
    };
    write_json(&shard_doc_path, &shard_doc)?;
    let _dir_lock = if sharded {
        drop(dir_lock);
        None
    } else {
        Some(dir_lock)
    };

    let mut warned = false;
    let (mut computed, mut skipped) = (0usize, 0usize);
    // Every stage's detail lines go to the log (and stderr with -v); the
    // terminal shows the stages and the summary.
    let log_path = if sharded {
        out.join("logs").join(format!("{}.log", spec.stem()))
    } else {
        out.join("run.log")
    };
    if let Some(d) = log_path.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let lines = Lines::to_log(&log_path, a.verbose)?;
    let stage = |what: &str| {
        lines.out(&format!("== {what}"));
        if !a.verbose {
            obs.stage(what);
        }
    };
    // The log is appended to (a rerun keeps the earlier lines): each
    // invocation starts with what it is.
    lines.out(&format!(
        "== {} run {} --out {}: shard {spec} of run {}, participants {}",
        crate::WRITTEN_BY,
        a.dataset.display(),
        out.display(),
        short(&run_id),
        if mine.is_empty() {
            "(none)".to_string()
        } else {
            mine.join(", ")
        }
    ));
    // Each participant's recordings, by content: part of its stage keys.
    let mut pkeys = std::collections::BTreeMap::new();
    for p in &mine {
        let mut parts = vec![
            run_id.clone(),
            super::shard::code_id().to_string(),
            p.clone(),
        ];
        for t in m.trials.iter().filter(|t| &t.participant == p) {
            let r = InputRef::of(&root.join(&t.path))
                .with_context(|| format!("hashing trial {} of participant {p}", t.index))?;
            parts.push(format!("{} {} {}", t.path, r.bytes, r.sha256));
        }
        pkeys.insert(p.clone(), parts);
    }
    let key = |p: &str, unit: &str| -> String {
        let mut v: Vec<&str> = pkeys[p].iter().map(String::as_str).collect();
        v.push(unit);
        key_of(&v)
    };
    let mut all_keys: Vec<String> = Vec::new();

    stage("learn");
    // The participants not up to date learn in parallel, each unit's lines
    // held and written in participant order.
    let mut learning = Vec::new();
    for p in &mine {
        let (unit, k) = (format!("{p}/learn"), key(p, "learn"));
        all_keys.push(k.clone());
        // Its output: the last snapshot, which the simulations need.
        let last = m
            .trials
            .iter()
            .filter(|t| &t.participant == p && t.role == Role::Learn)
            .map(|t| t.index)
            .max()
            .unwrap_or(0);
        let output = out_path(&out, &["models", p, &format!("model_trial_{last:02}.json")])?;
        if let Some(o) = up_to_date(&stages, &unit, &k, &output)? {
            note(&mut warned, o);
            skipped += 1;
            continue;
        }
        stages.start(&unit)?;
        learning.push((unit, k, p.clone(), lines.held()));
    }
    let learned: Vec<Result<Outcome>> = learning
        .par_iter()
        .map(|(_, _, p, held)| {
            super::learn::run(
                &Learn {
                    dataset: a.dataset.clone(),
                    participant: Some(p.clone()),
                    trials: None,
                    out: out.join("models"),
                    cell: Some(cell_path.clone()),
                    seed: a.seed,
                    init_components: 12,
                    learner: a.learner,
                    batch: false,
                    force: true,
                    allow_outside_paths: a.allow_outside_paths,
                    worker: a.worker.clone(),
                    lines: held.clone(),
                },
                &Quiet,
            )
        })
        .collect();
    for ((unit, k, _, held), o) in learning.iter().zip(learned) {
        lines.release(held);
        let o = o?;
        note(&mut warned, o);
        stages.finish(unit, k, o)?;
        computed += 1;
    }
    let mut sims = Vec::new();
    let mut predicts = Vec::new();
    let mut model_refs = Vec::new();
    for p in &mine {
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
        predicts.push((
            p.clone(),
            Predict {
                run: model(snap(last.index), None),
                out: out_path(&out, &["predict", p])?,
                mode: Mode::MomentMatching,
                table_stride: 10,
            },
        ));
        let sim_dir = out_path(&out, &["sim", p])?;
        let mut group = |run: ModelRun,
                         dir: String,
                         avoidance: Vec<Avoidance>,
                         w: Option<String>,
                         edit: &dyn Fn(&mut Simulate)| {
            let mut s = Simulate {
                run,
                out: sim_dir.join(&dir),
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
                guard_every: crate::plan::receding::DEFAULT_GUARD_EVERY,
                timings: false,
                force: true,
            };
            edit(&mut s);
            sims.push((p.clone(), format!("{p}/sim/{dir}"), s));
        };
        let none = |_: &mut Simulate| {};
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
            group(
                model(snap(0), Some(first.index.to_string())),
                format!("learning/trial_{:02}", first.index),
                vec![Avoidance::Predicted],
                None,
                &none,
            );
        }
        for w in regular.windows(2) {
            let (prev, t) = (w[0], w[1]);
            let before = if t.role == Role::Learn {
                prev.index
            } else {
                last.index
            };
            group(
                model(snap(before), Some(t.index.to_string())),
                format!("learning/trial_{:02}", t.index),
                vec![Avoidance::Predicted],
                None,
                &none,
            );
        }
        let last_model = || model(snap(last.index), None);
        group(
            last_model(),
            "test".into(),
            vec![Avoidance::Predicted, Avoidance::ConstantVariance],
            None,
            &|s| s.viz = true,
        );
        // The constant-variance baseline again with Sigma_const matched to
        // the predictor's own regular-case variance (the paper's rule).
        group(
            last_model(),
            "test-matched".into(),
            vec![Avoidance::ConstantVariance],
            None,
            &|s| s.sigma_const_m = Some(SigmaConst::Matched),
        );
        group(
            last_model(),
            "safe-stop".into(),
            vec![Avoidance::Predicted],
            None,
            &|s| s.safe_stop = true,
        );
        // Beyond the paper: the separation constraint and link points, against the soft cost.
        let sep = cell.params().task.min_separation_m;
        group(
            last_model(),
            "separation".into(),
            vec![Avoidance::Predicted],
            None,
            &|s| s.separation_m = Some(sep),
        );
        group(
            last_model(),
            "link-points".into(),
            vec![Avoidance::Predicted],
            None,
            &|s| s.link_points = 2,
        );
        if !sweep.is_empty() {
            let ws = sweep
                .iter()
                .map(|w| w.to_string())
                .collect::<Vec<_>>()
                .join(",");
            group(
                last_model(),
                "sweep".into(),
                vec![Avoidance::Predicted],
                Some(ws),
                &none,
            );
        }
    }
    // Prediction and simulation in one parallel pool: both need only the
    // learned snapshots.
    enum Work {
        Predict(Box<Predict>),
        Simulate(Box<Simulate>),
    }
    // Each unit with its participant, name and main output; the ones not
    // up to date go into the pool.
    let units = predicts
        .into_iter()
        .map(|(p, pa)| {
            let output = pa.out.join("metrics.json");
            (
                p.clone(),
                format!("{p}/predict"),
                output,
                Work::Predict(Box::new(pa)),
            )
        })
        .chain(sims.into_iter().map(|(p, unit, s)| {
            let output = s.out.join("simulate-summary.json");
            (p, unit, output, Work::Simulate(Box::new(s)))
        }));
    let mut todo = Vec::new();
    for (p, unit, output, w) in units {
        let k = key(&p, &unit);
        all_keys.push(k.clone());
        match up_to_date(&stages, &unit, &k, &output)? {
            Some(o) => {
                note(&mut warned, o);
                skipped += 1;
            }
            None => {
                stages.start(&unit)?;
                todo.push((unit, k, w));
            }
        }
    }
    let predicting = todo
        .iter()
        .filter(|t| matches!(t.2, Work::Predict(_)))
        .count();
    stage(&format!(
        "predict and simulate ({} predictions, {} simulation runs in parallel)",
        predicting,
        todo.len() - predicting
    ));
    let (total, done) = (todo.len() as u64, std::sync::atomic::AtomicU64::new(0));
    // One trial's forecasts with one snapshot are the same in every
    // simulation stage (test, sweep, safe stop, ...): computed once, replayed.
    let forecasts = simulate::ForecastCache::new(simulate::FORECAST_CACHE_BYTES);
    let outcomes: Vec<Result<Outcome>> = todo
        .into_par_iter()
        .map(|(unit, k, w)| {
            let o = match &w {
                Work::Predict(pa) => super::predict::run_with(pa, &forecasts),
                Work::Simulate(s) => simulate::run_with(s, &Quiet, &forecasts),
            }
            .and_then(|o| stages.finish(&unit, &k, o).map(|()| o));
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            obs.progress(n, total, "simulate");
            o
        })
        .collect();
    obs.finish();
    for o in outcomes {
        note(&mut warned, o?);
        computed += 1;
    }
    stage("tables");
    // The participants' partitions are independent: written in parallel,
    // their lines and stage marks in participant order.
    let mut tabling = Vec::new();
    for p in &mine {
        let (unit, k) = (format!("{p}/tables"), key(p, "tables"));
        all_keys.push(k.clone());
        let output = out_path(&out, &["deliveries", &format!("participant={p}")])?;
        if up_to_date(&stages, &unit, &k, &output)?.is_some() {
            skipped += 1;
            continue;
        }
        stages.start(&unit)?;
        let trials: std::collections::BTreeMap<String, u32> = m
            .trials
            .iter()
            .filter(|t| &t.participant == p)
            .map(|t| (t.path.clone(), t.index))
            .collect();
        tabling.push((unit, k, p.clone(), trials));
    }
    let tabled: Vec<Result<usize>> = tabling
        .par_iter()
        .map(|(_, _, p, trials)| super::partitions::write_participant(&out, p, trials, &run_id))
        .collect();
    for ((unit, k, p, _), n) in tabling.iter().zip(tabled) {
        let n = n?;
        lines.out(&format!("participant {p}: {n} partition files"));
        stages.finish(unit, k, Outcome::Ok)?;
        computed += 1;
    }
    let doc = RunDoc {
        header: Header::new(RUN_FORMAT, RUN_SCHEMA),
        command: "coworker run".into(),
        dataset: a.dataset.to_string_lossy().into_owned(),
        manifest: manifest_ref,
        cell: InputRef {
            path: cell_path.to_string_lossy().into_owned(),
            ..InputRef::of(&cell_path)?
        },
        seed: a.seed,
        learner: a.learner,
        w: cell_w,
        sweep,
        participants: participants.clone(),
        models: model_refs,
        parameters: cell.params().clone(),
        stages: Stages {
            learn: "models".into(),
            predict: "predict".into(),
            simulate: "sim".into(),
            report: "report".into(),
        },
    };
    shard_doc.status = "done".into();
    shard_doc.outcome = Some(super::shard::outcome_name(Outcome::from_warned(warned)).into());
    shard_doc.computed = computed;
    shard_doc.skipped = skipped;
    shard_doc.run = Some(doc.clone());
    write_json(&shard_doc_path, &shard_doc)?;
    let mut report = None;
    if !sharded {
        write_if_changed(&out.join("run.json"), &doc)?;
        let k = key_of(&all_keys.iter().map(String::as_str).collect::<Vec<_>>());
        match stages.done("report", &k)? {
            Some(o) if computed == 0 && out.join("report/index.html").is_file() => {
                note(&mut warned, o);
                skipped += 1;
            }
            _ => {
                stages.start("report")?;
                stage("report");
                let summary = report::run(&Report {
                    run_dir: out.clone(),
                    out: None,
                    compare: None,
                    lines: lines.clone(),
                })?;
                note(&mut warned, summary.outcome);
                stages.finish("report", &k, summary.outcome)?;
                computed += 1;
                report = Some(summary);
            }
        }
    }
    Ok(RunSummary {
        dir: out,
        log: log_path,
        report,
        outcome: Outcome::from_warned(warned),
        shard: spec,
        participants: mine,
        computed,
        skipped,
    })
}

/// The `run` options of `a` besides the dataset, the shard and `--out`,
/// as a command line would give them.
fn rerun_options(a: &Run) -> String {
    let quote = |v: &str| -> String {
        if !v.is_empty()
            && v.chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_./,:=+@".contains(c))
        {
            v.to_string()
        } else {
            format!("'{}'", v.replace('\'', "'\\''"))
        }
    };
    let mut o = vec![
        format!("--seed {}", a.seed),
        format!("--learner {}", a.learner.name()),
        format!("--sweep {}", quote(&a.sweep)),
    ];
    if let Some(c) = &a.cell {
        o.push(format!("--cell {}", quote(&c.to_string_lossy())));
    }
    if a.allow_outside_paths {
        o.push("--allow-outside-paths".into());
    }
    let w = &a.worker;
    let divisor = w.person_id_divisor.map(|d| d.to_string());
    for (flag, v) in [
        ("--worker", &w.worker),
        ("--person-id", &w.person_id),
        ("--person-id-divisor", &divisor),
        ("--person", &w.person),
        ("--start", &w.start),
        ("--end", &w.end),
    ] {
        if let Some(v) = v {
            o.push(format!("{flag} {}", quote(v)));
        }
    }
    o.join(" ")
}

/// Removes the entries of `dir` whose name `doomed` picks (a directory
/// whole), looking into the other directories too when `recurse`.
fn remove_where(dir: &Path, recurse: bool, doomed: &dyn Fn(&str) -> bool) -> Result<()> {
    if !dir.is_dir() {
        return Ok(());
    }
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let p = e
            .with_context(|| format!("reading {}", dir.display()))?
            .path();
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        match (doomed(&name), p.is_dir()) {
            (true, true) => std::fs::remove_dir_all(&p),
            (true, false) => std::fs::remove_file(&p),
            (false, true) if recurse => {
                remove_where(&p, true, doomed)?;
                Ok(())
            }
            _ => Ok(()),
        }
        .with_context(|| format!("removing {}", p.display()))?;
    }
    Ok(())
}

/// The temporary files and directories of interrupted atomic writes
/// (`.<name>.tmp-<pid>-<n>`, see [`crate::io::atomic`]).
fn temporary(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp-")
}

/// The stored outcome of `unit` if its mark holds `key` and its main
/// output is still there (a deleted output is recomputed).
fn up_to_date(stages: &Marks, unit: &str, key: &str, output: &Path) -> Result<Option<Outcome>> {
    Ok(stages.done(unit, key)?.filter(|_| output.exists()))
}

fn note(warned: &mut bool, o: Outcome) {
    *warned |= o == Outcome::Warnings;
}

/// Writes `run.json` unless it already holds the same document (a rerun
/// that changes nothing leaves it untouched).
pub fn write_if_changed(path: &Path, doc: &RunDoc) -> Result<()> {
    let same = crate::pipeline::files::read_json::<RunDoc>(path, RUN_FORMAT, RUN_SCHEMA)
        .ok()
        .and_then(|old| Some(serde_json::to_value(&old).ok()? == serde_json::to_value(doc).ok()?))
        .unwrap_or(false);
    if same {
        return Ok(());
    }
    write_json(path, doc)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rerun_options_as_a_command_line_gives_them() {
        let mut a = Run {
            dataset: "d".into(),
            out: None,
            cell: None,
            seed: 7,
            learner: crate::predict::model::Learner::Robust,
            sweep: "0,50".into(),
            force: true,
            verbose: true,
            allow_outside_paths: false,
            worker: Default::default(),
            shard: ShardSpec::WHOLE,
        };
        assert_eq!(rerun_options(&a), "--seed 7 --learner robust --sweep 0,50");
        a.cell = Some("my cells/it's.toml".into());
        a.allow_outside_paths = true;
        a.worker.person = Some("7".into());
        a.worker.person_id_divisor = Some(1000);
        a.sweep = String::new();
        assert_eq!(
            rerun_options(&a),
            "--seed 7 --learner robust --sweep '' --cell 'my cells/it'\\''s.toml' --allow-outside-paths \
             --person-id-divisor 1000 --person 7"
        );
    }
}
