//! `coworker simulate`: the closed loop over trials (worker replayed, arm
//! simulated at 1 kHz), per mode and w: a state file per trial and the
//! per-delivery metrics table.

use super::files::{
    write_json, Header, SafeStopRecord, SegmentRecord, SimRunRecord, SimulateSummary,
    SUMMARY_FORMAT, SUMMARY_SCHEMA,
};
use super::{Mode, ModelInputs, ModelRun, Outcome, Progress, SigmaConst};
use crate::io::manifest::InputRef;
use crate::io::manifest::Trial;
use crate::io::table::{write_csv, write_parquet};
use crate::io::viz_mcap::write_viz;
use crate::plan::receding::Planner;
use crate::plan::solver::SolveOptions;
use crate::plan::{Avoidance, Separation};
use crate::predict::model::{median_predicted_std, Forecaster, Predictor};
use crate::predict::tape::{Recorder, Replayer, Tape};
use crate::sim::{simulate, SafeStopParams, SimRun, SimSettings};
use crate::track::Resampled;
use anyhow::{bail, Context, Result};
use polars::prelude::Column;
use rayon::prelude::*;
use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// Schema version of `coworker.sim` Parquet files.
const SIM_SCHEMA: u32 = 1;

/// `--sigma-const-m matched`: the median predicted std of the simulation's
/// rollout mode over the regular trials the snapshot learned (its
/// `trials_seen`), each forecast causally as in `predict`.
fn matched_sigma_const(inp: &ModelInputs, mode: Mode) -> Result<f64> {
    if inp.model.trials_seen.is_empty() || inp.predictor.is_untrained() {
        bail!(
            "--sigma-const-m matched needs a snapshot that has learned trials (this one has none)"
        );
    }
    let mut tracks = Vec::with_capacity(inp.model.trials_seen.len());
    for rel in &inp.model.trials_seen {
        tracks.push(inp.track(rel)?.0);
    }
    let mut f = super::forecaster(
        &inp.predictor,
        inp.model.calibration.as_ref(),
        mode,
        &inp.cell,
    )?;
    let t_p = inp.cell.params().predictor.t_p_steps;
    let s = median_predicted_std(f.as_mut(), &tracks.iter().collect::<Vec<_>>(), t_p)
        .context("--sigma-const-m matched: the learned trials give no forecast")?;
    inp.lines.err(&format!(
        "Sigma_const matched: {s:.4} m (median predicted std, {mode:?} rollout, over the {} learned trials)",
        tracks.len()
    ));
    Ok(s)
}

/// `simulate`'s parameters.
#[derive(Debug, Clone)]
pub struct Simulate {
    /// The model, dataset and trials.
    pub run: ModelRun,
    /// Output directory: `<avoidance>_w<w>/<participant>/trial_NN.sim.parquet`,
    /// segments.csv, simulate-summary.json.
    pub out: PathBuf,
    /// Avoidance modes to run.
    pub avoidance: Vec<Avoidance>,
    /// Weights w of the potential, comma-separated (a sweep; default: the cell's).
    pub w: Option<String>,
    /// Rollout mode of the worker prediction.
    pub mode: Mode,
    /// Interior potential points per link besides the elbow and end point.
    pub link_points: usize,
    /// Warm start only (no basin guard).
    pub no_basin_guard: bool,
    /// Control steps (1 ms) per row of the state file.
    pub decimate: usize,
    /// Safe stop on a lasting abnormality or a lost worker.
    pub safe_stop: bool,
    /// Also write each trial's Foxglove replay.
    pub viz: bool,
    /// Update the models after each trial (one cycle); trials of a mode then run in order.
    pub learn_online: bool,
    /// Run the basin guard's extra starts every N sensor steps.
    pub guard_every: usize,
    /// Record solve wall times in simulate-summary.json.
    pub timings: bool,
    /// Minimum-separation constraint, m (beyond the paper).
    pub separation_m: Option<f64>,
    /// Sigma_const of the constant-variance baseline (default: the cell's).
    pub sigma_const_m: Option<SigmaConst>,
    /// Also write each trial's closed loop as a rosbag2 recording (MCAP):
    /// the worker as replayed, the arm's JointState and `/tf` at this rate,
    /// Hz; with a `manifest.toml` and `cell.toml` per mode and w, so the
    /// recordings are a dataset `audit` reads.
    pub record_hz: Option<f64>,
    /// Replace existing state files.
    pub force: bool,
}

/// The cache key of the plain moment-matching rollouts of the snapshot
/// `model` over the recording at `recording` (shared by `predict`'s causal
/// run and the closed loop's adaptive forecaster).
pub(crate) fn raw_rollout_key(model: &InputRef, recording: &std::path::Path) -> String {
    format!(
        "{}\u{0}moment-matching rollouts\u{0}{}",
        model.sha256,
        recording.display()
    )
}

/// Largest memory [`ForecastCache::new`] lets its tapes hold: about 140
/// trials of the shipped cell's length (1.8 MB each), far more than the
/// handful a run works on at once.
pub const FORECAST_CACHE_BYTES: usize = 256 << 20;

/// The worker forecasts of each (model, rollout mode, recording) simulated,
/// kept so that the other simulations of that trial with that model (other
/// avoidance modes, w, planner options) replay them instead of rolling the
/// mixture out again ([`crate::predict::tape`]: replay is exact, call by
/// call). A cache serves one cell. The oldest tapes are dropped once the
/// tapes held exceed the cap. Simulations with `learn_online` (the model
/// changes between trials) neither use nor fill it. It also holds the plain
/// moment-matching rollouts of each test trial ([`raw_rollout_key`]), which
/// `predict`'s causal run makes and the closed loops' adaptive forecaster
/// wraps: whichever comes first records them for the other.
#[derive(Debug)]
pub struct ForecastCache {
    cap_bytes: usize,
    inner: Mutex<CacheInner>,
}

#[derive(Debug, Default)]
struct CacheInner {
    tapes: HashMap<String, Arc<Tape>>,
    order: VecDeque<String>,
    bytes: usize,
}

impl ForecastCache {
    /// An empty cache holding at most `cap_bytes` of tapes.
    pub fn new(cap_bytes: usize) -> Self {
        Self {
            cap_bytes,
            inner: Mutex::new(CacheInner::default()),
        }
    }

    fn get(&self, key: &str) -> Option<Arc<Tape>> {
        let c = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        c.tapes.get(key).cloned()
    }

    /// Runs `sim` with `f`'s forecasts replayed from the tape of `key` when
    /// there is one, and otherwise recorded into one for the next
    /// simulation (kept only when `sim` succeeds and made a call). Without a
    /// key, `f` alone.
    pub(crate) fn with_forecasts<T, E>(
        &self,
        key: Option<String>,
        f: &mut dyn Forecaster,
        sim: impl FnOnce(&mut dyn Forecaster) -> Result<T, E>,
    ) -> Result<T, E> {
        let Some(key) = key else {
            return sim(f);
        };
        if let Some(tape) = self.get(&key) {
            return sim(&mut Replayer::new(f, &tape));
        }
        let mut rec = Recorder::new(f);
        let r = sim(&mut rec);
        if r.is_ok() {
            self.put(key, rec.into_tape());
        }
        r
    }

    fn put(&self, key: String, tape: Tape) {
        let size = tape.bytes();
        // (An empty tape: the calls were answered by an outer tape.)
        if size > self.cap_bytes || tape.is_empty() {
            return;
        }
        let mut c = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        if c.tapes.contains_key(&key) {
            return;
        }
        while c.bytes + size > self.cap_bytes {
            let Some(old) = c.order.pop_front() else {
                break;
            };
            if let Some(t) = c.tapes.remove(&old) {
                c.bytes -= t.bytes();
            }
        }
        c.bytes += size;
        c.order.push_back(key.clone());
        c.tapes.insert(key, Arc::new(tape));
    }
}

/// Simulates the closed loop over the selected trials, per mode and w.
pub fn run(a: &Simulate, bar: Progress) -> Result<Outcome> {
    run_with(a, bar, &ForecastCache::new(FORECAST_CACHE_BYTES))
}

/// [`run`] with the forecasts shared through `cache` (one per cell: `coworker
/// run` shares one across its simulation stages).
pub fn run_with(a: &Simulate, bar: Progress, cache: &ForecastCache) -> Result<Outcome> {
    let inp = ModelInputs::load(&a.run)?;
    let cell_w = inp.cell.params().planner.w;
    let ws: Vec<f64> = match &a.w {
        None => vec![cell_w],
        Some(list) => list
            .split(',')
            .map(|s| {
                s.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|w| w.is_finite() && *w >= 0.0)
                    .with_context(|| format!("--w: {s:?} is not a weight >= 0"))
            })
            .collect::<Result<_>>()?,
    };
    if let Some(d) = a.separation_m {
        if !(d.is_finite() && d > 0.0) {
            bail!("--separation-m must be a distance > 0 m, got {d}");
        }
    }
    let sigma_const = match a.sigma_const_m {
        None => inp.cell.params().planner.sigma_const_m,
        Some(SigmaConst::Std(s)) => s,
        Some(SigmaConst::Matched) => matched_sigma_const(&inp, a.mode)?,
    };
    let sigma_const_from = match a.sigma_const_m {
        None => "cell",
        Some(SigmaConst::Std(_)) => "option",
        Some(SigmaConst::Matched) => "matched",
    };
    // The provenance records the planner parameters as run (with the override).
    let mut planner_params = inp.cell.params().planner.clone();
    planner_params.sigma_const_m = sigma_const;
    let separation = a.separation_m.map(|distance_m| Separation {
        distance_m,
        weight: 1e5,
    });
    let modes: Vec<Avoidance> = a.avoidance.clone();
    let mode = a.mode;
    let settings = SimSettings {
        decimate: a.decimate,
        safe_stop: a
            .safe_stop
            .then(|| SafeStopParams::from_cell(&inp.cell))
            .transpose()?,
        viz: a.viz,
        record_every: record_every(a.record_hz, inp.cell.params().planner.dt_fb_s)?,
    };
    // w does not matter without avoidance: that mode runs once, at w = 0.
    let ws_of = |av: Avoidance| {
        if av == Avoidance::None {
            vec![0.0]
        } else {
            ws.clone()
        }
    };
    // Every (mode, w, trial) is one job; jobs run in parallel (rayon) and
    // are written and summarised in job order, so output does not depend
    // on the number of threads.
    let mut jobs = Vec::new();
    for &av in &modes {
        for w in ws_of(av) {
            let dir = a.out.join(format!("{}_w{w}", av.name()));
            for t in &inp.trials {
                let path = crate::io::untrusted::out_path(
                    &dir,
                    &[&t.participant, &format!("trial_{:02}.sim.parquet", t.index)],
                )?;
                if path.exists() && !a.force {
                    bail!(
                        "{} already exists; pass --force to replace it",
                        path.display()
                    );
                }
                jobs.push((av, w, t, path));
            }
        }
    }
    let total = jobs.len() as u64;
    let done = AtomicU64::new(0);
    let model_ref = InputRef::of(&a.run.model)?;
    // With --learn-online the trials of one (mode, w) run in order, the
    // predictor updated after each (one cycle) as in the paper's system;
    // otherwise every job is independent.
    let groups: Vec<Vec<usize>> = if a.learn_online {
        let mut g: Vec<Vec<usize>> = Vec::new();
        for (i, j) in jobs.iter().enumerate() {
            match g.last_mut() {
                Some(last) if jobs[last[0]].0 == j.0 && jobs[last[0]].1 == j.1 => last.push(i),
                _ => g.push(vec![i]),
            }
        }
        g
    } else {
        (0..jobs.len()).map(|i| vec![i]).collect()
    };
    let one = |(av, w, t, path): &(Avoidance, f64, &Trial, PathBuf),
               predictor: &Predictor|
     -> Result<(SimRun, bool, Resampled)> {
        let (track, wn, origin_ns) = inp.track_at(&t.path)?;
        let mut planner = Planner::new(&inp.cell, *av, SolveOptions::closed_loop(), a.link_points);
        planner.set_w(*w);
        planner.set_basin_guard(!a.no_basin_guard);
        planner.set_separation(separation);
        planner.set_guard_every(a.guard_every);
        planner.set_sigma_const(sigma_const);
        // The forecasts depend on the model, the rollout mode and the track
        // only (the replay checks the track call by call); with
        // --learn-online the model changes between trials.
        let key = (!a.learn_online).then(|| {
            format!(
                "{}\u{0}{mode:?}\u{0}{}",
                model_ref.sha256,
                inp.root.join(&t.path).display()
            )
        });
        let closed_loop = |f: &mut dyn Forecaster| {
            simulate(predictor, f, &track, &inp.cell, &mut planner, &settings)
        };
        // A test trial's adaptive forecasts wrap the plain moment-matching
        // rollouts that `predict`'s causal run of the same snapshot makes
        // (`coworker run` predicts in moment matching with the same cache):
        // when this trial's own tape is not there yet, those rollouts are
        // replayed from (or recorded for) `predict` under their own key.
        let shares_rollouts = mode == Mode::Adaptive
            && t.role == crate::io::manifest::Role::Test
            && !predictor.is_untrained();
        let raw_key = key
            .as_ref()
            .filter(|k| shares_rollouts && cache.get(k).is_none())
            .map(|_| raw_rollout_key(&model_ref, &inp.root.join(&t.path)));
        let r = match raw_key {
            Some(raw) => {
                let mut g = super::gmr_forecaster(predictor, Mode::MomentMatching)?;
                cache.with_forecasts(Some(raw), &mut g, |g| {
                    let mut ad = crate::predict::model::Adaptive::new(g);
                    cache.with_forecasts(key, &mut ad, closed_loop)
                })
            }
            None => {
                let mut f =
                    super::forecaster(predictor, inp.model.calibration.as_ref(), mode, &inp.cell)?;
                cache.with_forecasts(key, f.as_mut(), closed_loop)
            }
        }
        .with_context(|| format!("simulating {}", t.path))?;
        let prov = serde_json::json!({
            "command": "coworker simulate",
            "model": model_ref,
            "recording": InputRef { path: t.path.clone(), ..InputRef::of(&inp.root.join(&t.path))? },
            "participant": t.participant, "trial": t.index, "label": t.label,
            "avoidance": av.name(), "w": w, "rollout_mode": format!("{mode:?}"),
            "link_points": a.link_points, "basin_guard": !a.no_basin_guard, "guard_every": a.guard_every,
            "decimate": a.decimate, "safe_stop": a.safe_stop, "learn_online": a.learn_online, "separation_m": a.separation_m,
            "planner": &planner_params,
            "sigma_const_from": sigma_const_from,
            "arm": inp.cell.params().arm, "task": inp.cell.params().task,
        })
        .to_string();
        write_parquet(path, sim_columns(&r), "coworker.sim", SIM_SCHEMA, &prov)?;
        if a.viz {
            write_viz(
                &viz_path(path),
                &r.viz,
                &r.events,
                inp.cell.params().task.body_radius_m,
            )?;
        }
        if settings.record_every > 0 {
            let dir = record_path(path);
            let msgs = crate::sim::record::messages(&inp.cell, &track, &r.arm, origin_ns);
            crate::io::rosbag2::write_bag(&dir, &record_topics(&inp.cell)?, &msgs)
                .with_context(|| format!("writing {}", dir.display()))?;
        }
        let n = done.fetch_add(1, Ordering::Relaxed) + 1;
        bar.progress(n, total, &t.path);
        Ok((r, wn, track))
    };
    let per_group: Vec<Vec<Result<(SimRun, bool)>>> = groups
        .par_iter()
        .map(|g| {
            let mut predictor = inp.predictor.clone();
            let mut out = Vec::with_capacity(g.len());
            for &i in g {
                match one(&jobs[i], &predictor) {
                    Ok((r, wn, track)) => {
                        if a.learn_online {
                            match Predictor::learn(
                                Some(predictor.clone()),
                                &track,
                                &inp.cell,
                                &inp.model.learn,
                            ) {
                                Ok((p, _)) => predictor = p,
                                Err(e) => {
                                    out.push(Err(anyhow::Error::from(e).context(format!(
                                        "learning online from {}",
                                        jobs[i].2.path
                                    ))));
                                    continue;
                                }
                            }
                        }
                        out.push(Ok((r, wn)));
                    }
                    Err(e) => out.push(Err(e)),
                }
            }
            out
        })
        .collect();
    let results: Vec<Result<(SimRun, bool)>> = per_group.into_iter().flatten().collect();
    let mut rows = Vec::new();
    let mut summary = Vec::new();
    let mut warned = false;
    let names: Vec<String> = inp
        .cell
        .positions()
        .iter()
        .map(|p| p.name.clone())
        .collect();
    for ((av, w, t, path), res) in jobs.iter().zip(results) {
        let (r, wn) = res?;
        let (av, w) = (*av, *w);
        warned |= wn;
        let unfinished = r.segments.iter().filter(|s| s.waiting_s.is_none()).count();
        warned |= unfinished > 0 || r.solver.converged < r.solver.solves;
        let f6 = |v: Option<f64>| v.map(|x| format!("{x:.6}")).unwrap_or_default();
        let label = format!("{:?}", t.label).to_lowercase();
        let mut seg_json = Vec::new();
        for s in &r.segments {
            // Infinite (no walk phase) is written as empty / null.
            let walking = Some(s.min_distance_end_walking_m).filter(|d| d.is_finite());
            rows.push(vec![
                av.name().to_string(),
                format!("{w}"),
                t.participant.clone(),
                t.index.to_string(),
                label.clone(),
                names[s.from].clone(),
                names[s.to].clone(),
                format!("{:.3}", s.started_s),
                f6(s.worker_arrived_s),
                f6(s.robot_reached_s),
                f6(s.waiting_s),
                format!("{:.6}", s.min_distance_end_m),
                format!("{:.6}", s.min_distance_elbow_m),
                format!("{:.6}", s.min_distance_links_m),
                format!("{:.3}", s.time_below_separation_s),
                s.contacts.to_string(),
                s.missed.to_string(),
                f6(walking),
                s.cause.map(|c| c.name().to_string()).unwrap_or_default(),
                format!("{:.3}", s.min_motion_s),
            ]);
            seg_json.push(SegmentRecord {
                from: names[s.from].clone(),
                to: names[s.to].clone(),
                started_s: s.started_s,
                worker_arrived_s: s.worker_arrived_s,
                robot_reached_s: s.robot_reached_s,
                waiting_s: s.waiting_s,
                min_distance_end_m: s.min_distance_end_m,
                min_distance_elbow_m: s.min_distance_elbow_m,
                min_distance_links_m: s.min_distance_links_m,
                min_distance_end_walking_m: walking,
                time_below_separation_s: s.time_below_separation_s,
                contacts: s.contacts,
                missed: s.missed,
                cause: s.cause.map(|c| c.name().to_string()),
                min_motion_s: Some(s.min_motion_s),
            });
        }
        let min_d = r
            .segments
            .iter()
            .map(|s| s.min_distance_end_m)
            .fold(f64::INFINITY, f64::min);
        // A fold from +0: an empty f64 sum is -0 and would print as "-0.00".
        let wait = r
            .segments
            .iter()
            .filter_map(|s| s.waiting_s)
            .fold(0.0, |a, b| a + b);
        inp.lines.out(&format!(
            "{} w={w} {}/{:02} {:?}: {} deliveries ({} unfinished), waiting {:.2} s over the finished ones, end point >= {:.3} m from the worker while delivering, {} solves ({} converged){}",
            av.name(), t.participant, t.index, t.label, r.segments.len(), unfinished, wait, min_d,
            r.solver.solves, r.solver.converged,
            if a.safe_stop { format!(", {} safe stops", r.safe_stops.len()) } else { String::new() }
        ));
        let rel = path.strip_prefix(&a.out).unwrap_or(path);
        summary.push(SimRunRecord {
            avoidance: av.name().into(),
            w,
            participant: t.participant.clone(),
            trial: t.index,
            label: t.label,
            recording: t.path.clone(),
            sim_file: rel.to_string_lossy().into_owned(),
            viz_file: a.viz.then(|| viz_path(rel).to_string_lossy().into_owned()),
            deliveries: r.segments.len(),
            unfinished,
            solves: r.solver.solves,
            converged: r.solver.converged,
            iterations_mean: r.solver.iterations as f64 / r.solver.solves.max(1) as f64,
            iterations_max: r.solver.max_iterations,
            cold_won: r.solver.cold_won,
            joint_limit_steps: r.joint_limit_steps,
            torque_limit_steps: r.torque_limit_steps,
            solve_wall_mean_ms: a
                .timings
                .then(|| 1e3 * r.solver.wall_total_s / r.solver.solves.max(1) as f64),
            solve_wall_max_ms: a.timings.then_some(1e3 * r.solver.wall_max_s),
            segments: seg_json,
            safe_stop: a.safe_stop,
            separation_m: a.separation_m,
            link_points: a.link_points,
            sigma_const_m: (av == Avoidance::ConstantVariance).then_some(sigma_const),
            sigma_const_from: sigma_const_from.into(),
            safe_stops: r
                .safe_stops
                .iter()
                .map(|e| SafeStopRecord {
                    reason: e.reason.name().into(),
                    start_s: e.start_s,
                    end_s: e.end_s,
                    at_rest_s: e.at_rest_s,
                    max_score: e.max_score.is_finite().then_some(e.max_score),
                })
                .collect(),
        });
    }
    bar.finish();
    let header = [
        "avoidance",
        "w",
        "participant",
        "trial",
        "label",
        "from",
        "to",
        "started_s",
        "worker_arrived_s",
        "robot_reached_s",
        "waiting_s",
        "min_distance_end_m",
        "min_distance_elbow_m",
        "min_distance_links_m",
        "time_below_separation_s",
        "contacts",
        "missed",
        "min_distance_end_walking_m",
        "cause",
        "min_motion_s",
    ];
    write_csv(&a.out.join("segments.csv"), &header, &rows)?;
    if settings.record_every > 0 {
        write_record_manifests(a, &inp, &jobs)?;
    }
    write_json(
        &a.out.join("simulate-summary.json"),
        &SimulateSummary {
            header: Header::new(SUMMARY_FORMAT, SUMMARY_SCHEMA),
            model: model_ref,
            model_trials_seen: inp.model.trials_seen.len(),
            runs: summary,
        },
    )?;
    Ok(Outcome::from_warned(warned))
}

/// Control steps per recorded arm sample at `hz` (0 without a recording).
fn record_every(hz: Option<f64>, dt_fb_s: f64) -> Result<usize> {
    let Some(hz) = hz else {
        return Ok(0);
    };
    let every = 1.0 / (hz * dt_fb_s);
    if !(hz.is_finite() && hz > 0.0 && every >= 0.999) {
        bail!(
            "--record-hz must be a rate > 0 Hz and at most the control rate {} Hz, got {hz}",
            1.0 / dt_fb_s
        );
    }
    Ok(every.round() as usize)
}

/// `trial_NN.sim.parquet` -> `trial_NN.record` (a rosbag2 directory).
fn record_path(p: &std::path::Path) -> std::path::PathBuf {
    let name = p
        .file_name()
        .map(|n| n.to_string_lossy().replace(".sim.parquet", ".record"))
        .unwrap_or_default();
    p.with_file_name(name)
}

/// The topics of a closed-loop recording, in [`crate::sim::record`]'s order.
fn record_topics(cell: &crate::cell::Cell) -> Result<Vec<crate::io::rosbag2::TopicSpec>> {
    use crate::io::rosbag2::TopicSpec;
    let lib = crate::io::msg::library::Library::shipped();
    let def = |t: &str| {
        lib.full_text(t)
            .with_context(|| format!("the shipped message library lacks {t}"))
    };
    let s = &cell.params().sensor;
    let spec = |name: &str, type_name: &str| -> Result<TopicSpec> {
        Ok(TopicSpec {
            name: name.into(),
            type_name: type_name.into(),
            definition: def(type_name)?,
        })
    };
    Ok(vec![
        spec(&s.worker_topic, "geometry_msgs/msg/PointStamped")?,
        spec(&s.joint_topic, "sensor_msgs/msg/JointState")?,
        spec("/tf", "tf2_msgs/msg/TFMessage")?,
        spec("/tf_static", "tf2_msgs/msg/TFMessage")?,
    ])
}

/// One `manifest.toml` (and the cell file) per mode and w over the
/// recordings written there, the trials' labels and roles as in the
/// source dataset: a dataset `audit` (and `learn`) read.
fn write_record_manifests(
    a: &Simulate,
    inp: &ModelInputs,
    jobs: &[(Avoidance, f64, &Trial, PathBuf)],
) -> Result<()> {
    use crate::io::atomic;
    use crate::io::manifest::{Manifest, Provenance};
    let mut dirs: Vec<(PathBuf, Vec<&Trial>, Avoidance, f64)> = Vec::new();
    for (av, w, t, _) in jobs {
        let dir = a.out.join(format!("{}_w{w}", av.name()));
        match dirs.last_mut() {
            Some(d) if d.0 == dir => d.1.push(t),
            _ => dirs.push((dir, vec![t], *av, *w)),
        }
    }
    for (dir, trials, av, w) in dirs {
        let cell_path = dir.join("cell.toml");
        atomic::write_file(&cell_path, toml::to_string(inp.cell.params())?.as_bytes())
            .with_context(|| format!("writing {}", cell_path.display()))?;
        let mut parameters = toml::Table::new();
        parameters.insert("avoidance".into(), av.name().into());
        parameters.insert("w".into(), w.into());
        parameters.insert("mode".into(), format!("{:?}", a.mode).into());
        if let Some(hz) = a.record_hz {
            parameters.insert("record_hz".into(), hz.into());
        }
        let mut m = Manifest::new(
            &format!(
                "{} recorded by simulate ({} w={w})",
                inp.cell.params().name,
                av.name()
            ),
            Provenance {
                command: "coworker simulate --record".into(),
                seed: None,
                inputs: vec![InputRef::of(&a.run.model)?],
                parameters,
            },
        );
        for t in trials {
            let rel = format!("{}/trial_{:02}.record", t.participant, t.index);
            m.trials.push(Trial {
                path: rel,
                ..(*t).clone()
            });
        }
        let mp = dir.join("manifest.toml");
        atomic::write_file(&mp, m.to_toml().as_bytes())
            .with_context(|| format!("writing {}", mp.display()))?;
    }
    Ok(())
}

/// `trial_NN.sim.parquet` -> `trial_NN.viz.mcap`.
fn viz_path(p: &std::path::Path) -> std::path::PathBuf {
    let name = p
        .file_name()
        .map(|n| n.to_string_lossy().replace(".sim.parquet", ".viz.mcap"))
        .unwrap_or_default();
    p.with_file_name(name)
}

fn sim_columns(r: &SimRun) -> Vec<Column> {
    let c = &r.table;
    vec![
        Column::new("t_s".into(), &c.t_s),
        Column::new("theta1_rad".into(), &c.theta1),
        Column::new("theta2_rad".into(), &c.theta2),
        Column::new("dtheta1_rad_s".into(), &c.dtheta1),
        Column::new("dtheta2_rad_s".into(), &c.dtheta2),
        Column::new("tau1_nm".into(), &c.tau1),
        Column::new("tau2_nm".into(), &c.tau2),
        Column::new("end_x_m".into(), &c.end_x),
        Column::new("end_y_m".into(), &c.end_y),
        Column::new("elbow_x_m".into(), &c.elbow_x),
        Column::new("elbow_y_m".into(), &c.elbow_y),
        Column::new("worker_x_m".into(), &c.worker_x),
        Column::new("worker_y_m".into(), &c.worker_y),
        Column::new("pred_x_m".into(), &c.pred_x),
        Column::new("pred_y_m".into(), &c.pred_y),
        Column::new("pred_sigma_max_m".into(), &c.pred_sigma_max),
        Column::new("state".into(), &c.state),
        Column::new("delivering_to".into(), &c.delivering_to),
        Column::new("dist_end_m".into(), &c.dist_end_m),
        Column::new("dist_elbow_m".into(), &c.dist_elbow_m),
        Column::new("safe_stop".into(), &c.safe_stop),
        Column::new("abnormality_d2".into(), &c.abnormality_d2),
    ]
}
