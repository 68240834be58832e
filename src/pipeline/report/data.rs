//! What the report reads from a run directory, through the typed run files
//! (refusing other kinds and newer schemas), and the figures derived from it
//! that several sections share: the headline, the irregular-trial pairs, the
//! w sweep and the separation findings.

use crate::cell::Cell;
use crate::io::manifest::Label;
use crate::io::table::read_parquet;
use crate::pipeline::files::{
    read_json, CurveRow, LearningCurve, MetricsRow, PredictMetrics, RunDoc, SimRunRecord,
    SimulateSummary, CURVE_FORMAT, CURVE_SCHEMA, METRICS_FORMAT, METRICS_SCHEMA, RUN_FORMAT,
    RUN_SCHEMA, SUMMARY_FORMAT, SUMMARY_SCHEMA,
};
use crate::predict::model::Metrics;
use crate::report::{fmt_opt, intervals_below, mean, roc_auc};
use anyhow::{bail, Context, Result};
use polars::prelude::DataType;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One delivery of a simulated trial.
#[derive(Debug, Clone)]
pub struct Seg {
    pub from: String,
    pub to: String,
    pub waiting_s: Option<f64>,
    pub min_end: f64,
    pub min_elbow: f64,
    pub min_links: f64,
    pub below_s: f64,
    pub contacts: u64,
    pub missed: bool,
    /// When the delivery started (the worker left the position before), s.
    pub started_s: f64,
    /// When the worker arrived at the delivery's position, s.
    pub arrived_s: Option<f64>,
    /// Minimum end-point distance before the worker's arrival (the walk
    /// phase, summary schema 3); None without a walk phase or in older files.
    pub min_end_walking: Option<f64>,
    /// Why it did not finish (summary schema 4); None when it finished or
    /// in older files.
    pub cause: Option<String>,
}

/// (reason, start_s, at_rest_s, end_s, max_score) of a safe stop.
pub type StopRow = (String, f64, Option<f64>, Option<f64>, Option<f64>);

/// One simulated trial (mode, w) of a run.
#[derive(Debug, Clone)]
pub struct SimRow {
    pub group: String,
    pub avoidance: String,
    pub w: f64,
    pub participant: String,
    pub trial: u64,
    pub irregular: bool,
    pub recording: String,
    pub sim_file: PathBuf,
    /// The Foxglove replay, relative to the run directory, if written.
    pub viz_file: Option<String>,
    pub solves: u64,
    pub converged: u64,
    pub iterations_mean: f64,
    pub iterations_max: u64,
    pub cold_won: u64,
    pub segments: Vec<Seg>,
    /// Each safe stop.
    pub safe_stops: Vec<StopRow>,
    /// Sigma_const of a constant-variance run, m.
    pub sigma_const_m: Option<f64>,
}

impl SimRow {
    /// A simulated trial of `group` from its summary record; `base` is the
    /// summary's directory, `dir` the run directory.
    fn of(r: SimRunRecord, group: &str, base: &Path, dir: &Path) -> Self {
        let segments = r
            .segments
            .into_iter()
            .map(|g| Seg {
                from: g.from,
                to: g.to,
                waiting_s: g.waiting_s,
                min_end: g.min_distance_end_m,
                min_elbow: g.min_distance_elbow_m,
                min_links: g.min_distance_links_m,
                below_s: if g.time_below_separation_s.is_nan() {
                    0.0
                } else {
                    g.time_below_separation_s
                },
                contacts: u64::from(g.contacts),
                missed: g.missed,
                started_s: g.started_s,
                arrived_s: g.worker_arrived_s,
                min_end_walking: g.min_distance_end_walking_m,
                cause: g.cause,
            })
            .collect();
        // Safe-stop and constraint runs are their own modes, apart from the paper's.
        let mut avoidance = r.avoidance;
        if r.safe_stop {
            avoidance.push_str("+safe-stop");
        }
        if let Some(d) = r.separation_m {
            avoidance.push_str(&format!("+separation-{d}m"));
        }
        if r.link_points > 0 {
            avoidance.push_str(&format!("+link-points-{}", r.link_points));
        }
        if r.sigma_const_from == "matched" {
            avoidance.push_str("+matched");
        }
        Self {
            group: group.into(),
            avoidance,
            sigma_const_m: r.sigma_const_m,
            w: r.w,
            participant: r.participant,
            trial: u64::from(r.trial),
            irregular: r.label == Label::Irregular,
            recording: r.recording,
            sim_file: base.join(&r.sim_file),
            viz_file: r.viz_file.map(|v| {
                let p = base.join(v);
                p.strip_prefix(dir)
                    .unwrap_or(&p)
                    .to_string_lossy()
                    .into_owned()
            }),
            solves: r.solves,
            converged: r.converged,
            iterations_mean: r.iterations_mean,
            iterations_max: u64::from(r.iterations_max),
            cold_won: r.cold_won,
            segments,
            safe_stops: r
                .safe_stops
                .into_iter()
                .map(|e| (e.reason, e.start_s, e.at_rest_s, e.end_s, e.max_score))
                .collect(),
        }
    }

    pub fn min_end(&self) -> f64 {
        self.segments
            .iter()
            .map(|s| s.min_end)
            .fold(f64::INFINITY, f64::min)
    }
    /// The end point's minimum distance on the trial's first delivery, if
    /// it is `from` -> `to`, while the worker was still walking to it (the
    /// arm moving, the worker not yet arrived, eq. 3): the walk Start ->
    /// Task 1, where the paper's irregular patterns are performed (Sec.
    /// VI-B) and the dataset's are generated.
    pub fn first_walk(&self, from: &str, to: &str) -> Option<f64> {
        self.segments
            .first()
            .filter(|s| s.from == from && s.to == to)
            .and_then(|s| s.min_end_walking)
    }
}

/// Everything read from a run directory.
pub struct Run {
    pub dir: PathBuf,
    pub doc: RunDoc,
    pub cell: Cell,
    pub curves: BTreeMap<String, Vec<CurveRow>>,
    /// The learner that made each participant's models.
    pub learners: BTreeMap<String, crate::predict::model::Learner>,
    pub metrics: BTreeMap<String, Vec<MetricsRow>>,
    pub sims: Vec<SimRow>,
}

pub fn find_files(dir: &Path, name: &str, out: &mut Vec<PathBuf>) -> Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .collect::<std::io::Result<_>>()
        .with_context(|| format!("reading {}", dir.display()))?;
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let p = e.path();
        if p.is_dir() {
            find_files(&p, name, out)?;
        } else if p.file_name().is_some_and(|n| n == name) {
            out.push(p);
        }
    }
    Ok(())
}

pub fn load(dir: &Path) -> Result<Run> {
    let doc: RunDoc =
        read_json(&dir.join("run.json"), RUN_FORMAT, RUN_SCHEMA).with_context(|| {
            format!(
                "{} is not a run directory written by `coworker run`",
                dir.display()
            )
        })?;
    let cell = crate::pipeline::load_cell(Some(&dir.join("cell.toml")))?;
    let mut curves = BTreeMap::new();
    let mut learners = BTreeMap::new();
    let mut metrics = BTreeMap::new();
    for p in &doc.participants {
        let c: LearningCurve = read_json(
            &dir.join(format!("models/{p}/learning_curve.json")),
            CURVE_FORMAT,
            CURVE_SCHEMA,
        )?;
        curves.insert(p.clone(), c.rows);
        learners.insert(p.clone(), c.learner);
        let m: PredictMetrics = read_json(
            &dir.join(format!("predict/{p}/metrics.json")),
            METRICS_FORMAT,
            METRICS_SCHEMA,
        )?;
        metrics.insert(p.clone(), m.rows);
    }
    let mut files = Vec::new();
    if dir.join("sim").is_dir() {
        find_files(&dir.join("sim"), "simulate-summary.json", &mut files)?;
    }
    let mut sims = Vec::new();
    for path in files {
        let d: SimulateSummary = read_json(&path, SUMMARY_FORMAT, SUMMARY_SCHEMA)?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let rel = base.strip_prefix(dir.join("sim")).unwrap_or(&base);
        let group = rel
            .components()
            .nth(1)
            .map(|c| c.as_os_str().to_string_lossy().into_owned())
            .unwrap_or_default();
        for r in d.runs {
            sims.push(SimRow::of(r, &group, &base, dir));
        }
    }
    if sims.is_empty() {
        bail!(
            "{}: the run has no simulations (sim/**/simulate-summary.json)",
            dir.display()
        );
    }
    Ok(Run {
        dir: dir.to_path_buf(),
        doc,
        cell,
        curves,
        learners,
        metrics,
        sims,
    })
}

/// The headline numbers of a run (for pass/fail and --compare).
#[derive(Debug, Clone, Default)]
pub struct Headline {
    pub rows: Vec<(String, Option<f64>)>,
}

impl Headline {
    pub fn get(&self, k: &str) -> Option<f64> {
        self.rows.iter().find(|r| r.0 == k).and_then(|r| r.1)
    }
}

/// Integers without decimals, other values with four.
pub fn fmt_num(v: Option<f64>) -> String {
    match v {
        Some(x) if x.fract() == 0.0 && x.abs() < 1e15 => format!("{x:.0}"),
        _ => fmt_opt(v, 4),
    }
}

/// Unfinished deliveries of the configured system (predicted variance at
/// the cell's w) by cause, the most frequent first (ties by name); files
/// without causes count as `unclassified`.
pub fn main_causes(run: &Run) -> Vec<(String, usize)> {
    let w = run.cell.params().planner.w;
    let mut by: BTreeMap<String, usize> = BTreeMap::new();
    for r in run
        .sims
        .iter()
        .filter(|r| r.avoidance == "predicted" && r.w == w)
    {
        for g in r.segments.iter().filter(|g| g.waiting_s.is_none()) {
            let c = g.cause.clone().unwrap_or_else(|| "unclassified".into());
            *by.entry(c).or_default() += 1;
        }
    }
    let mut v: Vec<(String, usize)> = by.into_iter().collect();
    v.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    v
}

pub fn headline(run: &Run) -> Headline {
    let w = run.cell.params().planner.w;
    let main = |r: &&SimRow| r.avoidance == "predicted" && r.w == w;
    let regular_waits: Vec<f64> = run
        .sims
        .iter()
        .filter(main)
        .filter(|r| !r.irregular)
        .flat_map(|r| r.segments.iter().filter_map(|g| g.waiting_s))
        .collect();
    let deliveries = run
        .sims
        .iter()
        .filter(main)
        .map(|r| r.segments.len())
        .sum::<usize>();
    let missed = run
        .sims
        .iter()
        .filter(main)
        .map(|r| r.segments.iter().filter(|g| g.waiting_s.is_none()).count())
        .sum::<usize>();
    let (after_first, finished, in_time) = regular_after_first(run);
    let max_wait = run.cell.params().task.max_waiting_s;
    let share = |k: usize, n: usize| (n > 0).then(|| k as f64 / n as f64);
    let (cv_n, cv_done) = run
        .sims
        .iter()
        .filter(|r| r.group == "test" && r.avoidance == "constant-variance" && r.w == w)
        .flat_map(|r| &r.segments)
        .fold((0, 0), |(n, d), g| {
            (n + 1, d + usize::from(g.waiting_s.is_some()))
        });
    let irr = |av: &str| {
        run.sims
            .iter()
            .filter(|r| r.irregular && r.avoidance == av && r.w == w && r.group == "test")
            .map(SimRow::min_end)
            .fold(f64::INFINITY, f64::min)
    };
    let pairs = irregular_pairs(run);
    let larger = pairs.iter().filter(|p| p.predicted > p.constant).count();
    let with_matched: Vec<(f64, f64)> = pairs
        .iter()
        .filter_map(|p| p.matched.map(|m| (p.predicted, m.0)))
        .collect();
    let larger_matched = with_matched.iter().filter(|(p, m)| p > m).count();
    let walk_share = |matched: bool| {
        let v: Vec<bool> = pairs
            .iter()
            .filter_map(|p| p.larger_walk(matched))
            .collect();
        (!v.is_empty()).then(|| v.iter().filter(|b| **b).count() as f64 / v.len() as f64)
    };
    let with_matched_min = with_matched
        .iter()
        .map(|(_, m)| *m)
        .fold(f64::INFINITY, f64::min);
    let method = |name: &str, k: fn(&Metrics) -> f64| {
        mean(run.metrics.values().flat_map(|rows| {
            rows.iter()
                .filter(|r| r.trial == "all" && r.method == name)
                .map(|r| k(&r.metrics))
                .filter(|v| v.is_finite())
                .collect::<Vec<_>>()
        }))
    };
    let fin = |x: f64| x.is_finite().then_some(x);
    // The best fair baseline at a horizon: the smaller of the least-squares
    // window and the Kalman filter (each averaged over participants).
    let best = |k: fn(&Metrics) -> f64| {
        [method("cv_window", k), method("kalman_cv", k)]
            .into_iter()
            .flatten()
            .min_by(f64::total_cmp)
    };
    let stops = |irr: bool| {
        run.sims
            .iter()
            .filter(|r| r.group == "safe-stop" && r.irregular == irr)
            .map(|r| r.safe_stops.len())
            .sum::<usize>() as f64
    };
    Headline {
        rows: vec![
            (
                "mean waiting, regular trials (s)".into(),
                mean(regular_waits.iter().copied()),
            ),
            (
                "max waiting, regular trials (s)".into(),
                fin(regular_waits
                    .iter()
                    .copied()
                    .fold(f64::NEG_INFINITY, f64::max)),
            ),
            (
                "deliveries (predicted, cell w)".into(),
                Some(deliveries as f64),
            ),
            (
                "missed or unfinished deliveries".into(),
                Some(missed as f64),
            ),
            (
                "regular deliveries after each participant's first trial (predicted, cell w)"
                    .into(),
                Some(after_first as f64),
            ),
            (
                "of those, finished".into(),
                share(finished, after_first),
            ),
            (
                format!("of those, finished with waiting <= {max_wait} s"),
                share(in_time, after_first),
            ),
            (
                "test deliveries finished, constant variance (cell Sigma_const)".into(),
                share(cv_done, cv_n),
            ),
            (
                "min end-point distance, irregular, predicted variance (m)".into(),
                fin(irr("predicted")),
            ),
            (
                "min end-point distance, irregular, constant variance (m)".into(),
                fin(irr("constant-variance")),
            ),
            (
                "min end-point distance, irregular, constant variance matched (m)".into(),
                fin(with_matched_min),
            ),
            (
                "irregular trials where predicted keeps the larger distance".into(),
                (!pairs.is_empty()).then(|| larger as f64 / pairs.len() as f64),
            ),
            (
                "irregular trials where predicted keeps the larger distance, Sigma_const matched"
                    .into(),
                (!with_matched.is_empty())
                    .then(|| larger_matched as f64 / with_matched.len() as f64),
            ),
            (
                "irregular trials where predicted keeps the larger distance on the irregular walk (before arrival)"
                    .into(),
                walk_share(false),
            ),
            (
                "irregular trials where predicted keeps the larger distance on the irregular walk, Sigma_const matched"
                    .into(),
                walk_share(true),
            ),
            (
                "abnormality ROC AUC (mean D_M^2)".into(),
                abnormality_auc(run),
            ),
            (
                "ADE 1 s, GMR (m)".into(),
                method("gmr_MomentMatching", |m| m.ade_1s),
            ),
            (
                "ADE 1 s, best fair baseline (m)".into(),
                best(|m| m.ade_1s),
            ),
            (
                "ADE 2 s, GMR (m)".into(),
                method("gmr_MomentMatching", |m| m.ade_2s),
            ),
            (
                "ADE 2 s, best fair baseline (m)".into(),
                best(|m| m.ade_2s),
            ),
            (
                "95 % coverage at 1 s, GMR".into(),
                method("gmr_MomentMatching", |m| m.cov95_1s),
            ),
            (
                "95 % coverage at 1 s, GMR calibrated".into(),
                method("gmr_Calibrated", |m| m.cov95_1s),
            ),
            (
                "95 % coverage at 2 s, GMR calibrated".into(),
                method("gmr_Calibrated", |m| m.cov95_2s),
            ),
            ("safe stops, regular test trials".into(), Some(stops(false))),
            (
                "safe stops, irregular test trials".into(),
                Some(stops(true)),
            ),
            ("separation findings (predicted, cell w)".into(), None),
        ],
    }
}

/// The regular deliveries of the configured system (predicted variance, the
/// cell's w) after each participant's first learning trial (which runs on
/// the untrained system): the learning trials from the second on, and the
/// regular test trials not already among them (the last learning snapshot's
/// trial is simulated in both groups). Returns (deliveries, finished,
/// finished within `task.max_waiting_s`).
fn regular_after_first(run: &Run) -> (usize, usize, usize) {
    let w = run.cell.params().planner.w;
    let max_wait = run.cell.params().task.max_waiting_s;
    let main = |r: &&SimRow| r.avoidance == "predicted" && r.w == w && !r.irregular;
    let mut first: BTreeMap<&str, u64> = BTreeMap::new();
    for r in run
        .sims
        .iter()
        .filter(main)
        .filter(|r| r.group == "learning")
    {
        let e = first.entry(r.participant.as_str()).or_insert(r.trial);
        *e = (*e).min(r.trial);
    }
    let mut seen = std::collections::BTreeSet::new();
    let mut out = (0, 0, 0);
    let learning = run
        .sims
        .iter()
        .filter(main)
        .filter(|r| r.group == "learning");
    let test = run.sims.iter().filter(main).filter(|r| r.group == "test");
    for r in learning.chain(test) {
        if r.group == "learning" && first.get(r.participant.as_str()) == Some(&r.trial) {
            continue;
        }
        if !seen.insert((r.participant.as_str(), r.trial)) {
            continue;
        }
        for g in &r.segments {
            out.0 += 1;
            if let Some(wt) = g.waiting_s {
                out.1 += 1;
                out.2 += usize::from(wt <= max_wait);
            }
        }
    }
    out
}

/// (participant, trial, predicted min, constant min) of irregular test trials.
/// One irregular test trial simulated in both avoidance modes at the cell's w.
pub struct Pair {
    pub participant: String,
    pub trial: u64,
    /// Minimum end-point distance while delivering, predicted variance, m.
    pub predicted: f64,
    /// The same with constant variance, m.
    pub constant: f64,
    /// Deliveries finished (predicted, constant) of `deliveries`.
    pub finished: (usize, usize),
    pub deliveries: usize,
    /// Constant variance with Sigma_const matched to the predictor's
    /// regular-case variance (group `test-matched`), if run: (minimum
    /// distance m, deliveries finished, Sigma_const m).
    pub matched: Option<(f64, usize, f64)>,
    /// [`SimRow::first_walk`] of the predicted, constant and matched runs.
    pub walk: ModeDistances,
}

/// One irregular trial's distance, m, under predicted variance, the cell's
/// Sigma_const and the matched one (None where not run or not defined).
pub type ModeDistances = (Option<f64>, Option<f64>, Option<f64>);

impl Pair {
    /// Predicted keeps the larger walk-phase distance than the cell's
    /// (false) or the matched (true) baseline; None where either is missing.
    pub fn larger_walk(&self, matched: bool) -> Option<bool> {
        let other = if matched { self.walk.2 } else { self.walk.1 };
        Some(self.walk.0? > other?)
    }
}

pub fn irregular_pairs(run: &Run) -> Vec<Pair> {
    let w = run.cell.params().planner.w;
    // The irregular walk: the cycle's first leg (Start -> Task 1).
    let cycle = run.cell.cycle();
    let name = |i: Option<&usize>| {
        i.map(|&i| run.cell.positions()[i].name.clone())
            .unwrap_or_default()
    };
    let (from, to) = (name(cycle.first()), name(cycle.get(1)));
    let walk = |r: &SimRow| r.first_walk(&from, &to);
    let done = |r: &SimRow| r.segments.iter().filter(|s| s.waiting_s.is_some()).count();
    let mut out = Vec::new();
    for r in run
        .sims
        .iter()
        .filter(|r| r.irregular && r.group == "test" && r.avoidance == "predicted" && r.w == w)
    {
        if let Some(c) = run.sims.iter().find(|c| {
            c.group == "test"
                && c.avoidance == "constant-variance"
                && c.participant == r.participant
                && c.trial == r.trial
        }) {
            let matched_run = run.sims.iter().find(|m| {
                m.group == "test-matched"
                    && m.avoidance == "constant-variance+matched"
                    && m.w == w
                    && m.participant == r.participant
                    && m.trial == r.trial
            });
            let matched =
                matched_run.map(|m| (m.min_end(), done(m), m.sigma_const_m.unwrap_or(f64::NAN)));
            out.push(Pair {
                participant: r.participant.clone(),
                trial: r.trial,
                predicted: r.min_end(),
                constant: c.min_end(),
                finished: (done(r), done(c)),
                deliveries: r.segments.len(),
                matched,
                walk: (walk(r), walk(c), matched_run.and_then(walk)),
            });
        }
    }
    out
}

pub fn abnormality_rows(run: &Run) -> Vec<(String, String, bool, f64, f64, f64)> {
    let mut out = Vec::new();
    for (p, rows) in &run.metrics {
        for r in rows {
            if let Some(a) = r.abnormality_h1 {
                out.push((
                    p.clone(),
                    r.trial.clone(),
                    r.label == Some(Label::Irregular),
                    a.max,
                    a.mean,
                    a.fraction_above,
                ));
            }
        }
    }
    out
}

pub fn abnormality_auc(run: &Run) -> Option<f64> {
    let v: Vec<(f64, bool)> = abnormality_rows(run).iter().map(|r| (r.4, r.2)).collect();
    roc_auc(&v)
}

/// A numeric column of a table as f64 (nulls as NaN), errors naming the file.
pub fn f64_column(df: &polars::prelude::DataFrame, name: &str, path: &Path) -> Result<Vec<f64>> {
    let c = df
        .column(name)
        .with_context(|| format!("{}: no column {name}", path.display()))?
        .cast(&DataType::Float64)
        .with_context(|| format!("{}: column {name}", path.display()))?;
    let ca = c.f64()?;
    Ok((0..ca.len())
        .map(|i| ca.get(i).unwrap_or(f64::NAN))
        .collect())
}

/// One w of the sweep (predicted variance, test and sweep groups).
pub struct SweepPoint {
    pub w: f64,
    /// Mean waiting time of the regular trials, s.
    pub mean_wait: Option<f64>,
    /// Smallest and mean minimum end-point distance of the irregular trials, m.
    pub min_dist: Option<f64>,
    pub mean_dist: Option<f64>,
    /// Deliveries without a waiting time.
    pub unfinished: usize,
    /// Mean waiting of the regular trials with each unfinished delivery the
    /// worker arrived for counted from the arrival to the worker leaving
    /// that position (the next delivery's start): a lower bound on its wait,
    /// where the finished-only mean drops it. Deliveries with no later
    /// departure to bound them are left out. s.
    pub mean_wait_censored: Option<f64>,
}

/// Waits of one trial's deliveries with unfinished ones censored at the
/// worker's departure (see [`SweepPoint::mean_wait_censored`]).
pub fn censored_waits(segments: &[Seg]) -> Vec<f64> {
    let mut order: Vec<&Seg> = segments.iter().collect();
    order.sort_by(|a, b| a.started_s.total_cmp(&b.started_s));
    order
        .iter()
        .enumerate()
        .filter_map(
            |(i, g)| match (g.waiting_s, g.arrived_s, order.get(i + 1)) {
                (Some(w), _, _) => Some(w),
                (None, Some(a), Some(next)) if next.started_s.is_finite() => {
                    Some((next.started_s - a).max(0.0))
                }
                _ => None,
            },
        )
        .collect()
}

/// The w trade-off of a run, by increasing w.
pub fn sweep(run: &Run) -> Vec<SweepPoint> {
    let of = |r: &&SimRow| r.avoidance == "predicted" && r.group != "learning";
    let mut ws: Vec<f64> = run.sims.iter().filter(of).map(|r| r.w).collect();
    ws.sort_by(f64::total_cmp);
    ws.dedup();
    ws.into_iter()
        .map(|w| {
            let rs: Vec<&SimRow> = run.sims.iter().filter(of).filter(|r| r.w == w).collect();
            let dist: Vec<f64> = rs
                .iter()
                .filter(|r| r.irregular)
                .map(|r| r.min_end())
                .collect();
            let dmin = dist.iter().copied().fold(f64::INFINITY, f64::min);
            SweepPoint {
                w,
                mean_wait: mean(
                    rs.iter()
                        .filter(|r| !r.irregular)
                        .flat_map(|r| r.segments.iter().filter_map(|g| g.waiting_s)),
                ),
                min_dist: dmin.is_finite().then_some(dmin),
                mean_dist: mean(dist.iter().copied()),
                unfinished: rs
                    .iter()
                    .map(|r| r.segments.iter().filter(|g| g.waiting_s.is_none()).count())
                    .sum(),
                mean_wait_censored: mean(
                    rs.iter()
                        .filter(|r| !r.irregular)
                        .flat_map(|r| censored_waits(&r.segments)),
                ),
            }
        })
        .collect()
}

/// (time s, value) samples of a signal.
pub type Trace = Vec<(f64, f64)>;

/// Separation findings of one simulated trial from its state file, each
/// with the separation (end point or elbow, m) over time from `pad_s`
/// before to `pad_s` after it.
pub fn findings(
    r: &SimRow,
    min_sep: f64,
    pad_s: f64,
) -> Result<Vec<(crate::report::BelowInterval, Trace)>> {
    let df = read_parquet(&r.sim_file, "coworker.sim", 1)?;
    let col = |n: &str| f64_column(&df, n, &r.sim_file);
    let t = col("t_s")?;
    let de = col("dist_end_m")?;
    let dl = col("dist_elbow_m")?;
    let st = df
        .column("state")
        .with_context(|| format!("{}: no column state", r.sim_file.display()))?;
    let st = st.str()?;
    let active: Vec<bool> = (0..st.len())
        .map(|i| st.get(i).is_some_and(|s| s != "idle"))
        .collect();
    let d: Vec<f64> = de.iter().zip(&dl).map(|(a, b)| a.min(*b)).collect();
    Ok(intervals_below(&t, &d, &active, min_sep)
        .into_iter()
        .map(|iv| {
            let (a, b) = (iv.start_s - pad_s, iv.end_s + pad_s);
            let window = t
                .iter()
                .zip(&d)
                .filter(|(t, _)| (a..=b).contains(*t))
                .map(|(t, d)| (*t, *d))
                .collect();
            (iv, window)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::{censored_waits, load, Seg};

    /// A run directory built from the goldens, with `simulate-summary.json`
    /// of schema `v`: a schema-2 file (before the walk phase) loads with no
    /// walk minima, a schema-3 file with them.
    #[test]
    fn older_simulate_summaries_load_without_the_walk_phase() {
        let g = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/golden");
        let d = tempfile::tempdir().expect("tmp");
        let dir = d.path();
        let copy = |from: &str, to: &str| {
            let to = dir.join(to);
            std::fs::create_dir_all(to.parent().expect("parent")).expect("mkdir");
            std::fs::copy(g.join(from), &to).expect("copy golden");
        };
        copy("run-v2.json", "run.json");
        copy("cell-v0.toml", "cell.toml");
        for p in ["A", "B", "C", "D", "E"] {
            copy(
                "learning-curve-v1.json",
                &format!("models/{p}/learning_curve.json"),
            );
            copy(
                "predict-metrics-v1.json",
                &format!("predict/{p}/metrics.json"),
            );
        }
        for (v, has_walk) in [(2, false), (3, true)] {
            copy(
                &format!("simulate-summary-v{v}.json"),
                "sim/B/test/simulate-summary.json",
            );
            let run = load(dir).unwrap_or_else(|e| panic!("v{v}: {e:#}"));
            let segs: Vec<&Seg> = run.sims.iter().flat_map(|r| &r.segments).collect();
            assert!(segs.len() > 10, "v{v}: {} segments", segs.len());
            let walks: Vec<f64> = segs.iter().filter_map(|s| s.min_end_walking).collect();
            if has_walk {
                assert!(walks.len() * 2 > segs.len(), "v{v}: {} walks", walks.len());
                // The walk phase is part of the delivery movement.
                for s in &segs {
                    if let Some(w) = s.min_end_walking {
                        assert!(w.is_finite() && w >= s.min_end, "v{v}: {w} < {}", s.min_end);
                    }
                }
            } else {
                assert!(walks.is_empty(), "v{v}: {walks:?}");
            }
        }
    }

    fn seg(started_s: f64, arrived_s: Option<f64>, waiting_s: Option<f64>) -> Seg {
        Seg {
            from: String::new(),
            to: String::new(),
            waiting_s,
            min_end: 1.0,
            min_elbow: 1.0,
            min_links: 1.0,
            below_s: 0.0,
            contacts: 0,
            missed: waiting_s.is_none(),
            started_s,
            arrived_s,
            min_end_walking: None,
            cause: None,
        }
    }

    #[test]
    fn unfinished_deliveries_wait_until_the_worker_leaves() {
        // Out of order on purpose: the waits follow the delivery order.
        let segs = [
            seg(6.0, Some(7.5), None),      // unfinished: arrived 7.5, left at 10.0
            seg(1.0, Some(3.0), Some(0.4)), // finished
            seg(10.0, Some(11.0), None),    // unfinished: left at 20.0
            seg(20.0, None, None),          // never arrived: left out
        ];
        assert_eq!(censored_waits(&segs), vec![0.4, 2.5, 9.0]);
        // The last delivery unfinished: no departure bounds it.
        let last = [seg(1.0, Some(3.0), Some(0.4)), seg(6.0, Some(7.5), None)];
        assert_eq!(censored_waits(&last), vec![0.4]);
        assert!(censored_waits(&[]).is_empty());
    }
}
