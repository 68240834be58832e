//! `coworker report`: reads a run directory's versioned files (refusing
//! other kinds and newer schemas) and writes the safety-review report:
//! tables (CSV, Markdown, Parquet), SVG plots, the separation findings and a
//! self-contained `index.html`.

use super::files::{
    read_json, CurveRow, LearningCurve, MetricsRow, PredictMetrics, RunDoc, SimRunRecord,
    SimulateSummary, CURVE_FORMAT, CURVE_SCHEMA, METRICS_FORMAT, METRICS_SCHEMA, RUN_FORMAT,
    RUN_SCHEMA, SUMMARY_FORMAT, SUMMARY_SCHEMA,
};
use super::{Lines, Outcome};
use crate::cell::Cell;
use crate::io::manifest::Label;
use crate::io::table::{read_parquet, write_parquet};
use crate::predict::model::Metrics;
use crate::report::chart::{Chart, Reference, Series, Style};
use crate::report::html::{csp_meta, csv_cell, Ids};
use crate::report::{escape_html, fmt_opt, intervals_below, mean, roc_auc, Table};
use anyhow::{bail, Context, Result};
use polars::prelude::{Column, DataType};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Schema version of the report's tables.
const REPORT_SCHEMA: u32 = 1;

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
    pub metrics: BTreeMap<String, Vec<MetricsRow>>,
    pub sims: Vec<SimRow>,
}

fn find_files(dir: &Path, name: &str, out: &mut Vec<PathBuf>) -> Result<()> {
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
    let cell = super::load_cell(Some(&dir.join("cell.toml")))?;
    let mut curves = BTreeMap::new();
    let mut metrics = BTreeMap::new();
    for p in &doc.participants {
        let c: LearningCurve = read_json(
            &dir.join(format!("models/{p}/learning_curve.json")),
            CURVE_FORMAT,
            CURVE_SCHEMA,
        )?;
        curves.insert(p.clone(), c.rows);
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
        metrics,
        sims,
    })
}

/// The headline numbers of a run (for pass/fail and --compare).
#[derive(Debug, Clone, Default)]
struct Headline {
    rows: Vec<(String, Option<f64>)>,
}

impl Headline {
    fn get(&self, k: &str) -> Option<f64> {
        self.rows.iter().find(|r| r.0 == k).and_then(|r| r.1)
    }
}

/// Integers without decimals, other values with four.
fn fmt_num(v: Option<f64>) -> String {
    match v {
        Some(x) if x.fract() == 0.0 && x.abs() < 1e15 => format!("{x:.0}"),
        _ => fmt_opt(v, 4),
    }
}

fn headline(run: &Run) -> Headline {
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
                "ADE 1 s, constant velocity (m)".into(),
                method("constant_velocity", |m| m.ade_1s),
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

/// (participant, trial, predicted min, constant min) of irregular test trials.
/// One irregular test trial simulated in both avoidance modes at the cell's w.
struct Pair {
    participant: String,
    trial: u64,
    /// Minimum end-point distance while delivering, predicted variance, m.
    predicted: f64,
    /// The same with constant variance, m.
    constant: f64,
    /// Deliveries finished (predicted, constant) of `deliveries`.
    finished: (usize, usize),
    deliveries: usize,
    /// Constant variance with Sigma_const matched to the predictor's
    /// regular-case variance (group `test-matched`), if run: (minimum
    /// distance m, deliveries finished, Sigma_const m).
    matched: Option<(f64, usize, f64)>,
    /// [`SimRow::first_walk`] of the predicted, constant and matched runs.
    walk: ModeDistances,
}

/// One irregular trial's distance, m, under predicted variance, the cell's
/// Sigma_const and the matched one (None where not run or not defined).
type ModeDistances = (Option<f64>, Option<f64>, Option<f64>);

impl Pair {
    /// Predicted keeps the larger walk-phase distance than the cell's
    /// (false) or the matched (true) baseline; None where either is missing.
    fn larger_walk(&self, matched: bool) -> Option<bool> {
        let other = if matched { self.walk.2 } else { self.walk.1 };
        Some(self.walk.0? > other?)
    }
}

fn irregular_pairs(run: &Run) -> Vec<Pair> {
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

fn abnormality_rows(run: &Run) -> Vec<(String, String, bool, f64, f64, f64)> {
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

fn abnormality_auc(run: &Run) -> Option<f64> {
    let v: Vec<(f64, bool)> = abnormality_rows(run).iter().map(|r| (r.4, r.2)).collect();
    roc_auc(&v)
}

/// A numeric column of a table as f64 (nulls as NaN), errors naming the file.
fn f64_column(df: &polars::prelude::DataFrame, name: &str, path: &Path) -> Result<Vec<f64>> {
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
fn censored_waits(segments: &[Seg]) -> Vec<f64> {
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

/// Separation findings of one simulated trial from its state file.
fn findings(r: &SimRow, min_sep: f64) -> Result<Vec<crate::report::BelowInterval>> {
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
    Ok(intervals_below(&t, &d, &active, min_sep))
}

struct Out {
    dir: PathBuf,
    html: String,
    md: String,
    ids: Ids,
}

impl Out {
    fn table(&mut self, name: &str, title: &str, t: &Table, note: &str) -> Result<()> {
        let tdir = self.dir.join("tables");
        // Table and plot names can carry dataset names: one slug for the
        // file names and the element id.
        let name = &self.ids.id(name);
        let csv = {
            let mut w = String::new();
            let q = |c: &str| csv_cell(c);
            let _ = writeln!(
                w,
                "{}",
                t.header.iter().map(|h| q(h)).collect::<Vec<_>>().join(",")
            );
            for r in &t.rows {
                let _ = writeln!(
                    w,
                    "{}",
                    r.iter().map(|c| q(c)).collect::<Vec<_>>().join(",")
                );
            }
            w
        };
        crate::io::atomic::write_file(&tdir.join(format!("{name}.csv")), csv.as_bytes())?;
        let md = format!("## {title}\n\n{note}\n\n{}", t.markdown());
        crate::io::atomic::write_file(&tdir.join(format!("{name}.md")), md.as_bytes())?;
        // Parquet: a column is Float64 when every non-empty cell parses, else text.
        let cols: Vec<Column> = t
            .header
            .iter()
            .enumerate()
            .map(|(i, h)| {
                let cells: Vec<&str> = t.rows.iter().map(|r| r[i].as_str()).collect();
                let nums: Option<Vec<Option<f64>>> = cells
                    .iter()
                    .map(|c| {
                        if c.is_empty() {
                            Some(None)
                        } else {
                            c.parse::<f64>().ok().map(Some)
                        }
                    })
                    .collect();
                match nums {
                    Some(v) if !cells.is_empty() => Column::new(h.as_str().into(), v),
                    _ => Column::new(h.as_str().into(), cells),
                }
            })
            .collect();
        write_parquet(
            &tdir.join(format!("{name}.parquet")),
            cols,
            &format!("coworker.report.{name}"),
            REPORT_SCHEMA,
            &serde_json::json!({"command": "coworker report", "title": title}).to_string(),
        )?;
        let _ = write!(
            self.html,
            "<h2 id=\"{name}\">{}</h2>\n<p>{}</p>\n{}",
            escape_html(title),
            escape_html(note),
            t.html()
        );
        self.md.push_str(&md);
        self.md.push('\n');
        Ok(())
    }

    fn plot(&mut self, name: &str, c: &Chart, caption: &str) -> Result<()> {
        let name = &self.ids.id(&format!("plot-{name}"));
        let name = name.strip_prefix("plot-").unwrap_or(name);
        let svg = c.svg()?;
        crate::io::atomic::write_file(&self.dir.join(format!("plots/{name}.svg")), svg.as_bytes())?;
        crate::io::atomic::write_file(&self.dir.join(format!("plots/{name}.png")), &c.png()?)?;
        // Inline in the page without any XML prolog.
        let svg = svg
            .find("<svg")
            .map_or(svg.as_str(), |i| &svg[i..])
            .to_string();
        let _ = writeln!(
            self.html,
            "<figure id=\"plot-{name}\">{svg}<figcaption>{}</figcaption></figure>",
            escape_html(caption)
        );
        let _ = writeln!(self.md, "![{caption}](plots/{name}.svg)\n");
        Ok(())
    }
}

/// The page's one script (allowed by the Content-Security-Policy by its
/// hash): a self-check for headless review, how many plots laid out at a
/// visible size.
const PAGE_SCRIPT: &str = "\n// Self-check for headless review: how many plots laid out at a visible size.\nvar figs = document.querySelectorAll('figure svg'), shown = 0;\nfigs.forEach(function (s) { var b = s.getBoundingClientRect(); if (b.width > 100 && b.height > 100) shown++; });\ndocument.body.setAttribute('data-plots-rendered', shown + '/' + figs.length);\n";

/// `report`'s parameters.
#[derive(Debug, Clone)]
pub struct Report {
    /// Run directory written by `run`.
    pub run_dir: PathBuf,
    /// Output directory (default: `<run_dir>/report`).
    pub out: Option<PathBuf>,
    /// A second run directory to compare against, side by side.
    pub compare: Option<PathBuf>,
    /// Where detail lines go.
    pub lines: Lines,
}

/// What the report tells its reader first.
#[derive(Debug, Clone)]
pub struct ReportSummary {
    /// `PASS` or `FAIL`: every requirement of the cell's `[task]` met.
    pub verdict: &'static str,
    /// The requirements with their values and results.
    pub requirements: Table,
    /// The headline numbers.
    pub headline: Table,
    /// The page.
    pub index: PathBuf,
    /// How the report finished.
    pub outcome: Outcome,
}

/// Reads the run directory and writes the report.
pub fn run(a: &Report) -> Result<ReportSummary> {
    let run = load(&a.run_dir)?;
    let out_dir = a.out.clone().unwrap_or_else(|| run.dir.join("report"));
    let other = a.compare.as_deref().map(load).transpose()?;
    let tp = run.cell.params().task.clone();
    let w_cell = run.cell.params().planner.w;
    let min_sep = tp.min_separation_m;
    let mut o = Out {
        dir: out_dir.clone(),
        html: String::new(),
        md: String::from("# coworker safety-review report\n\n"),
        ids: Ids::new(),
    };
    let mut head = headline(&run);

    // Separation findings (predicted and constant variance at the cell's w, learning and test).
    let mut find = Table::new(&[
        "participant",
        "trial",
        "label",
        "avoidance",
        "w",
        "recording",
        "start_s",
        "end_s",
        "min_distance_m",
        "min_at_s",
        "replay",
    ]);
    let mut main_findings = 0usize;
    // Read once per state file; the modes table reuses the counts.
    let mut finding_count: BTreeMap<&Path, usize> = BTreeMap::new();
    for r in run.sims.iter().filter(|r| r.w == w_cell) {
        let ivs = findings(r, min_sep)?;
        finding_count.insert(&r.sim_file, ivs.len());
        for iv in ivs {
            if r.avoidance == "predicted" {
                main_findings += 1;
            }
            find.push(vec![
                r.participant.clone(),
                r.trial.to_string(),
                if r.irregular { "irregular" } else { "regular" }.into(),
                r.avoidance.clone(),
                format!("{}", r.w),
                r.recording.clone(),
                format!("{:.3}", iv.start_s),
                format!("{:.3}", iv.end_s),
                format!("{:.4}", iv.min_value),
                format!("{:.3}", iv.min_at_s),
                r.viz_file.clone().unwrap_or_default(),
            ]);
        }
    }
    if let Some(r) = head
        .rows
        .iter_mut()
        .find(|r| r.0.starts_with("separation findings"))
    {
        r.1 = Some(main_findings as f64);
    }

    // Pass/fail.
    let max_wait = head.get("max waiting, regular trials (s)");
    let sep_pass = main_findings == 0;
    let wait_pass = max_wait.is_some_and(|m| m <= tp.max_waiting_s)
        && head.get("missed or unfinished deliveries") == Some(0.0);
    let mut pf = Table::new(&["requirement", "value", "result"]);
    pf.push(vec![
        format!(
            "separation >= {min_sep} m while the robot moves (predicted variance, w = {w_cell})"
        ),
        format!("{main_findings} intervals below"),
        if sep_pass { "PASS" } else { "FAIL" }.into(),
    ]);
    pf.push(vec![
        format!(
            "waiting <= {} s per delivery, every delivery finished (regular trials)",
            tp.max_waiting_s
        ),
        format!(
            "max {} s, {} missed/unfinished",
            fmt_opt(max_wait, 3),
            fmt_opt(head.get("missed or unfinished deliveries"), 0)
        ),
        if wait_pass { "PASS" } else { "FAIL" }.into(),
    ]);
    o.table("requirements", "Requirements", &pf, "Pass/fail against the cell's [task] requirements (min_separation_m, max_waiting_s), on the configured system (predicted variance at the cell's w).")?;
    let mut hl = Table::new(&["metric", "value"]);
    for (k, v) in &head.rows {
        hl.push(vec![k.clone(), fmt_num(*v)]);
    }
    o.table("headline", "Headline", &hl, "Summary of the run.")?;
    if let Some(other) = &other {
        let oh = headline(other);
        let mut t = Table::new(&["metric", "this run", "compared run", "difference"]);
        for (k, v) in &head.rows {
            let ov = oh.get(k);
            t.push(vec![
                k.clone(),
                fmt_num(*v),
                fmt_num(ov),
                fmt_num(v.zip(ov).map(|(a, b)| a - b)),
            ]);
        }
        o.table(
            "compare",
            "Comparison",
            &t,
            &format!(
                "This run ({}) against {}.",
                run.dir.display(),
                other.dir.display()
            ),
        )?;
    }
    o.table(
        "findings",
        "Safety findings: separation below the requirement",
        &find,
        &format!("Every interval where the end point or the elbow was closer than {min_sep} m to the worker's observed position while the robot was moving (delivering or returning), at the cell's w. Times are seconds from the recording's first sample, which is the log time of the replay (`replay`, a viz.mcap for Foxglove: worker, predicted 2-sigma ellipses, plan, arm, events): open it and seek to `min_at_s`."),
    )?;

    // Waiting time per participant x trial x segment (Figs. 12-14).
    let mut wt = Table::new(&[
        "participant",
        "trial",
        "segment",
        "waiting_s",
        "missed",
        "min_distance_end_m",
    ]);
    let mut regular: Vec<&SimRow> = run
        .sims
        .iter()
        .filter(|r| {
            !r.irregular && r.avoidance == "predicted" && r.w == w_cell && r.group == "learning"
        })
        .collect();
    regular.sort_by(|a, b| (&a.participant, a.trial).cmp(&(&b.participant, b.trial)));
    for r in &regular {
        for g in &r.segments {
            wt.push(vec![
                r.participant.clone(),
                r.trial.to_string(),
                format!("{} -> {}", g.from, g.to),
                fmt_opt(g.waiting_s, 3),
                g.missed.to_string(),
                format!("{:.4}", g.min_end),
            ]);
        }
    }
    o.table("waiting_time", "Waiting time per participant, trial and segment (Figs. 12-14)", &wt, "Waiting time: from the worker's arrival at the working position (eq. 3 on the observed position) to the end of the robot's delivery movement (end point within task.target_tolerance_m of the target and at rest); 0 when the robot is there first; empty when the delivery was missed (the worker reached a later position first) or unfinished. Regular trials, each simulated with the model learned from the trials before it (trial 1 with the untrained system: the cell's working positions and no trajectory model, the worker forecast to stand still), predicted variance at the cell's w.")?;
    let segs: Vec<String> = {
        let mut v: Vec<String> = regular
            .iter()
            .flat_map(|r| r.segments.iter().map(|g| format!("{} -> {}", g.from, g.to)))
            .collect();
        v.sort();
        v.dedup();
        v
    };
    for (i, sg) in segs.iter().enumerate() {
        let mut c = Chart {
            title: format!("Waiting time, {sg}"),
            x_label: "trial".into(),
            y_label: "waiting time (s)".into(),
            y_from_zero: true,
            references: vec![Reference::Horizontal(
                tp.max_waiting_s,
                format!("max {} s", tp.max_waiting_s),
            )],
            ..Chart::default()
        };
        for p in run.curves.keys() {
            let pts = regular
                .iter()
                .filter(|r| &r.participant == p)
                .flat_map(|r| {
                    r.segments
                        .iter()
                        .filter(|g| &format!("{} -> {}", g.from, g.to) == sg)
                        .map(|g| (r.trial as f64, g.waiting_s.unwrap_or(f64::NAN)))
                })
                .collect();
            c.series.push(Series {
                name: p.clone(),
                points: pts,
                style: Style::LinePoints,
            });
        }
        o.plot(&format!("waiting_segment_{}", i + 1), &c, &format!("Waiting time per trial, {sg} (Figs. 12-14 equivalent); gaps are missed deliveries."))?;
    }

    // Minimum distance per irregular trial (Fig. 18).
    let pairs = irregular_pairs(&run);
    let mut md = Table::new(&[
        "participant",
        "trial",
        "predicted_variance_m",
        "constant_variance_m",
        "difference_m",
        "predicted_larger",
        "predicted_finished",
        "constant_finished",
        "matched_sigma_const_m",
        "constant_matched_m",
        "predicted_larger_matched",
        "matched_finished",
        "predicted_walk_m",
        "constant_walk_m",
        "predicted_larger_walk",
        "constant_matched_walk_m",
        "predicted_larger_matched_walk",
    ]);
    for p in &pairs {
        let m = p.matched;
        md.push(vec![
            p.participant.clone(),
            p.trial.to_string(),
            format!("{:.4}", p.predicted),
            format!("{:.4}", p.constant),
            format!("{:.4}", p.predicted - p.constant),
            (p.predicted > p.constant).to_string(),
            format!("{}/{}", p.finished.0, p.deliveries),
            format!("{}/{}", p.finished.1, p.deliveries),
            fmt_opt(m.map(|m| m.2), 4),
            fmt_opt(m.map(|m| m.0), 4),
            m.map_or(String::new(), |m| (p.predicted > m.0).to_string()),
            m.map_or(String::new(), |m| format!("{}/{}", m.1, p.deliveries)),
            fmt_opt(p.walk.0, 4),
            fmt_opt(p.walk.1, 4),
            p.larger_walk(false)
                .map_or(String::new(), |b| b.to_string()),
            fmt_opt(p.walk.2, 4),
            p.larger_walk(true).map_or(String::new(), |b| b.to_string()),
        ]);
    }
    o.table("min_distance_irregular", "Minimum distance per irregular trial: predicted against constant variance (Fig. 18)", &md, &format!("Minimum distance between the robot's end point and the worker's observed position during the delivery movements of each irregular test trial, at w = {w_cell}; constant variance is Sigma_const = ({} m)^2 I. The matched columns repeat the baseline with Sigma_const matched to the predictor (`simulate --sigma-const-m matched`: the median predicted std of the rollout over the regular trials the snapshot learned, the paper's rule \"considering ... the predicted variance in regular cases\"). The finished columns count deliveries that reached the target: an arm that keeps away by never delivering also keeps a large distance. The walk columns take the same minimum over the trial's first delivery (Start -> Task 1, where the irregular patterns are performed) before the worker's arrival at the task (eq. 3): while the arm moves towards the task: the irregular walk itself, without the handover at the task that follows it (whose target and pose are the same in every mode); empty where the first delivery is not Start -> Task 1 or had no walk phase.", run.cell.params().planner.sigma_const_m))?;
    // Each point an irregular trial: (baseline, predicted) against the
    // cell's Sigma_const and the matched one.
    let fig18 = |title: &str, points: &dyn Fn(&Pair) -> ModeDistances| Chart {
        title: title.into(),
        x_label: "constant variance (m)".into(),
        y_label: "predicted variance (m)".into(),
        series: vec![
            Series {
                name: format!("Sigma_const {} m", run.cell.params().planner.sigma_const_m),
                points: pairs
                    .iter()
                    .filter_map(|p| {
                        let (pv, c, _) = points(p);
                        Some((c?, pv?))
                    })
                    .collect(),
                style: Style::Points,
            },
            Series {
                name: "Sigma_const matched".into(),
                points: pairs
                    .iter()
                    .filter_map(|p| {
                        let (pv, _, m) = points(p);
                        Some((m?, pv?))
                    })
                    .collect(),
                style: Style::Points,
            },
        ],
        references: vec![Reference::Diagonal],
        y_from_zero: false,
    };
    o.plot("min_distance_irregular", &fig18("Minimum distance, irregular trials (Fig. 18)", &|p| (Some(p.predicted), Some(p.constant), p.matched.map(|m| m.0))), "Each point an irregular trial against a constant-variance baseline (the cell's Sigma_const, and Sigma_const matched to the predictor); above the diagonal the predicted variance kept the worker farther away.")?;
    o.plot("min_distance_irregular_walk", &fig18("Minimum distance on the irregular walk, before the arrival (Fig. 18)", &|p| p.walk), "As the plot before, over the trial's first delivery (Start -> Task 1, where the irregular patterns are performed) before the worker's arrival at the task: the irregular walk without the handover that follows it.")?;

    // The w trade-off (Fig. 10).
    let mut wtab = Table::new(&[
        "w",
        "mean_waiting_regular_s",
        "mean_waiting_regular_censored_s",
        "mean_min_distance_irregular_m",
        "min_min_distance_irregular_m",
        "unfinished_deliveries",
    ]);
    let (mut wpts, mut dpts) = (Vec::new(), Vec::new());
    for sp in sweep(&run) {
        wtab.push(vec![
            format!("{}", sp.w),
            fmt_opt(sp.mean_wait, 3),
            fmt_opt(sp.mean_wait_censored, 3),
            fmt_opt(sp.mean_dist, 4),
            fmt_opt(sp.min_dist, 4),
            sp.unfinished.to_string(),
        ]);
        wpts.push((sp.w, sp.mean_wait.unwrap_or(f64::NAN)));
        dpts.push((sp.w, sp.mean_dist.unwrap_or(f64::NAN)));
    }
    o.table("w_tradeoff", "The w trade-off (Fig. 10)", &wtab, "Test trials with the last snapshot, predicted variance: waiting time of the regular trial against the minimum end-point distance of the irregular trials, per w. mean_waiting_regular_s averages the finished deliveries only; mean_waiting_regular_censored_s also counts each unfinished delivery the worker arrived for, from the arrival to the worker leaving that position (a lower bound on its wait), so an arm that never arrives no longer lowers the mean.")?;
    o.plot(
        "w_waiting",
        &Chart {
            title: "Waiting time against w (Fig. 10)".into(),
            x_label: "w".into(),
            y_label: "mean waiting, regular (s)".into(),
            series: vec![Series {
                name: "waiting".into(),
                points: wpts,
                style: Style::LinePoints,
            }],
            references: vec![],
            y_from_zero: true,
        },
        "Mean waiting time of the regular test trials per w.",
    )?;
    o.plot(
        "w_distance",
        &Chart {
            title: "Minimum distance against w (Fig. 10)".into(),
            x_label: "w".into(),
            y_label: "mean min distance, irregular (m)".into(),
            series: vec![Series {
                name: "min distance".into(),
                points: dpts,
                style: Style::LinePoints,
            }],
            references: vec![Reference::Horizontal(min_sep, format!("{min_sep} m"))],
            y_from_zero: true,
        },
        "Mean over irregular test trials of the minimum end-point distance, per w.",
    )?;

    // Fig. 16/17 equivalents on the most critical irregular trial.
    if let Some((p, t)) = pairs
        .iter()
        .min_by(|a, b| a.predicted.total_cmp(&b.predicted))
        .map(|x| (x.participant.clone(), x.trial))
    {
        let pick = |av: &str| {
            run.sims.iter().find(|r| {
                r.group == "test"
                    && r.avoidance == av
                    && r.participant == p
                    && r.trial == t
                    && r.w == w_cell
            })
        };
        let reg = run.sims.iter().find(|r| {
            r.group == "test"
                && r.avoidance == "predicted"
                && r.participant == p
                && !r.irregular
                && r.w == w_cell
        });
        let mut paths = Chart {
            title: format!("Paths while delivering, {p} trial {t} (Fig. 16)"),
            x_label: "x (m)".into(),
            y_label: "y (m)".into(),
            ..Chart::default()
        };
        let mut dist = Chart {
            title: format!("Distance to the worker, {p} trial {t} (Fig. 17)"),
            x_label: "time (s)".into(),
            y_label: "end point to worker (m)".into(),
            references: vec![Reference::Horizontal(min_sep, format!("{min_sep} m"))],
            y_from_zero: true,
            ..Chart::default()
        };
        let mut worker_done = false;
        for (label, r) in [
            ("regular, predicted", reg),
            ("irregular, constant variance", pick("constant-variance")),
            ("irregular, predicted", pick("predicted")),
        ] {
            let Some(r) = r else { continue };
            let df = read_parquet(&r.sim_file, "coworker.sim", 1)?;
            let get = |n: &str| f64_column(&df, n, &r.sim_file);
            let sc = df.column("state")?.str()?;
            let st: Vec<bool> = (0..sc.len())
                .map(|i| sc.get(i) == Some("delivering"))
                .collect();
            let (tt, ex, ey, wx, wy, de) = (
                get("t_s")?,
                get("end_x_m")?,
                get("end_y_m")?,
                get("worker_x_m")?,
                get("worker_y_m")?,
                get("dist_end_m")?,
            );
            let pts = |xs: &[f64], ys: &[f64]| -> Vec<(f64, f64)> {
                xs.iter()
                    .zip(ys)
                    .zip(&st)
                    .map(|((x, y), on)| if *on { (*x, *y) } else { (f64::NAN, f64::NAN) })
                    .collect()
            };
            paths.series.push(Series {
                name: format!("robot, {label}"),
                points: pts(&ex, &ey),
                style: Style::Line,
            });
            if r.irregular && !worker_done {
                paths.series.push(Series {
                    name: "worker, irregular".into(),
                    points: pts(&wx, &wy),
                    style: Style::Line,
                });
                worker_done = true;
            }
            if r.irregular {
                dist.series.push(Series {
                    name: label.into(),
                    points: tt
                        .iter()
                        .zip(&de)
                        .zip(&st)
                        .map(|((a, b), on)| if *on { (*a, *b) } else { (*a, f64::NAN) })
                        .collect(),
                    style: Style::Line,
                });
            }
        }
        o.plot("paths", &paths, "End-point paths while delivering: the regular test trial, and the irregular trial with the smallest predicted-variance distance in both modes, with the worker's path.")?;
        o.plot("distance_over_time", &dist, "Distance between the end point and the worker while delivering, on that irregular trial (Fig. 17 equivalent).")?;
    }

    // Prediction accuracy and calibration per participant and learning trial.
    let mut lc = Table::new(&[
        "participant",
        "trial",
        "components",
        "prequential_ade_1s_m",
        "prequential_ade_2s_m",
        "prequential_coverage95_1s",
        "prequential_median_nll",
    ]);
    let mut lchart = Chart {
        title: "Learning curve: prequential ADE at 1 s".into(),
        x_label: "trial predicted (model of the trials before it)".into(),
        y_label: "ADE 1 s (m)".into(),
        y_from_zero: true,
        ..Chart::default()
    };
    for (p, rows) in &run.curves {
        let mut pts = Vec::new();
        for r in rows {
            let t = r.trial;
            lc.push(vec![
                p.clone(),
                t.to_string(),
                r.components.to_string(),
                fmt_opt(r.prequential_ade_1s_m, 4),
                fmt_opt(r.prequential_ade_2s_m, 4),
                fmt_opt(r.prequential_coverage95_1s, 3),
                fmt_opt(r.prequential_median_nll, 3),
            ]);
            if let Some(v) = r.prequential_ade_1s_m {
                pts.push((f64::from(t), v));
            }
        }
        lchart.series.push(Series {
            name: p.clone(),
            points: pts,
            style: Style::LinePoints,
        });
    }
    o.table("learning_curve", "Learning curves (prequential)", &lc, "Before each update, the next learning trial predicted by the current model: ADE at 1 and 2 s, 95 % ellipse coverage at 1 s, median NLL.")?;
    o.plot(
        "learning_curve",
        &lchart,
        "Prequential ADE at 1 s per participant over the learning trials.",
    )?;
    let mut acc = Table::new(&[
        "participant",
        "method",
        "ade_1s_m",
        "ade_2s_m",
        "fde_2s_m",
        "median_nll",
        "cov50_1s",
        "cov90_1s",
        "cov95_1s",
        "cov95_2s",
    ]);
    let mut cal = Chart {
        title: "Calibration at 1 s (held-out trials)".into(),
        x_label: "nominal coverage".into(),
        y_label: "empirical coverage".into(),
        references: vec![Reference::Diagonal],
        ..Chart::default()
    };
    for (p, rows) in &run.metrics {
        for r in rows.iter().filter(|r| r.trial == "all") {
            let m = &r.metrics;
            let fin = |v: f64| v.is_finite().then_some(v);
            acc.push(vec![
                p.clone(),
                r.method.clone(),
                fmt_opt(fin(m.ade_1s), 4),
                fmt_opt(fin(m.ade_2s), 4),
                fmt_opt(fin(m.fde_2s), 4),
                fmt_opt(fin(m.median_nll), 3),
                fmt_opt(fin(m.cov50_1s), 3),
                fmt_opt(fin(m.cov90_1s), 3),
                fmt_opt(fin(m.cov95_1s), 3),
                fmt_opt(fin(m.cov95_2s), 3),
            ]);
            if r.method == "gmr_MomentMatching" {
                cal.series.push(Series {
                    name: p.clone(),
                    points: vec![(0.5, m.cov50_1s), (0.9, m.cov90_1s), (0.95, m.cov95_1s)],
                    style: Style::LinePoints,
                });
            }
        }
    }
    o.table("prediction_accuracy", "Prediction accuracy and calibration on the held-out trials", &acc, "The last snapshot of each participant run causally over its test trials: ADE/FDE, median NLL and ellipse coverage, the GMR (three rollout modes: the paper's, moment matching, and moment matching with the model's calibration) against the constant-velocity baseline.")?;
    o.plot("calibration", &cal, "Empirical against nominal coverage of the predicted ellipses at 1 s (GMR, moment matching); the diagonal is perfect calibration.")?;

    // Abnormality score.
    let ab = abnormality_rows(&run);
    let mut at = Table::new(&[
        "participant",
        "trial",
        "label",
        "max_d2",
        "mean_d2",
        "fraction_above_threshold",
    ]);
    for r in &ab {
        at.push(vec![
            r.0.clone(),
            r.1.clone(),
            if r.2 { "irregular" } else { "regular" }.into(),
            format!("{:.3}", r.3),
            format!("{:.3}", r.4),
            format!("{:.4}", r.5),
        ]);
    }
    let auc_note = format!(
        "Per step the squared Mahalanobis distance of the observed position under the prediction made one step earlier; per trial its max, mean and the fraction above a_th,2(alpha). ROC AUC of the mean score, irregular against regular: {}.",
        fmt_opt(abnormality_auc(&run), 3)
    );
    o.table("abnormality", "Abnormality score per trial", &at, &auc_note)?;
    // Over time, for each participant's test trials (trajectory files).
    let a_th = crate::gauss::chi2_threshold(2, run.cell.params().predictor.alpha)?;
    for p in run.metrics.keys() {
        let mut c = Chart {
            title: format!("Abnormality score over time, participant {p}"),
            x_label: "time (s)".into(),
            y_label: "D_M^2, one step ahead".into(),
            references: vec![Reference::Horizontal(a_th, format!("a_th,2 = {a_th:.2}"))],
            y_from_zero: true,
            ..Chart::default()
        };
        let dir = run.dir.join(format!("predict/{p}/{p}"));
        let mut files: Vec<PathBuf> = match std::fs::read_dir(&dir) {
            Ok(rd) => rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.to_string_lossy().ends_with(".trajectory.parquet"))
                .collect(),
            Err(_) => Vec::new(),
        };
        files.sort();
        for f in files {
            let df = read_parquet(&f, "coworker.trajectory", 1)?;
            let get = |n: &str| f64_column(&df, n, &f);
            let (t, step, d2) = (get("t_s")?, get("step")?, get("abnormality_d2")?);
            let first = step.iter().copied().fold(f64::INFINITY, f64::min);
            let pts = t
                .iter()
                .zip(&step)
                .zip(&d2)
                .filter(|((_, s), _)| **s == first)
                .map(|((t, _), d)| (*t, *d))
                .collect();
            let name = f
                .file_name()
                .map(|n| n.to_string_lossy().replace(".trajectory.parquet", ""))
                .unwrap_or_default();
            c.series.push(Series {
                name,
                points: pts,
                style: Style::Line,
            });
        }
        o.plot(&format!("abnormality_{p}"), &c, &format!("Abnormality score of participant {p}'s test trials over time (every anchor the trajectory file keeps), with the chi-square threshold."))?;
    }

    // Safe stops (test trials simulated with --safe-stop).
    let ssr: Vec<&SimRow> = run.sims.iter().filter(|r| r.group == "safe-stop").collect();
    let mut sst = Table::new(&[
        "participant",
        "trial",
        "label",
        "reason",
        "start_s",
        "at_rest_s",
        "resumed_s",
        "stopped_s",
        "max_score_d2",
        "recording",
    ]);
    for r in &ssr {
        for e in &r.safe_stops {
            sst.push(vec![
                r.participant.clone(),
                r.trial.to_string(),
                if r.irregular { "irregular" } else { "regular" }.into(),
                e.0.clone(),
                format!("{:.3}", e.1),
                fmt_opt(e.2, 3),
                fmt_opt(e.3, 3),
                fmt_opt(e.3.map(|x| x - e.1), 3),
                fmt_opt(e.4, 2),
                r.recording.clone(),
            ]);
        }
    }
    let count = |irr: bool| {
        (
            ssr.iter()
                .filter(|r| r.irregular == irr && !r.safe_stops.is_empty())
                .count(),
            ssr.iter().filter(|r| r.irregular == irr).count(),
        )
    };
    let ((sr, nr), (si, ni)) = (count(false), count(true));
    let ss_min = ssr
        .iter()
        .filter(|r| r.irregular)
        .map(|r| r.min_end())
        .fold(f64::INFINITY, f64::min);
    o.table("safe_stops", "Safe stops", &sst, &format!(
        "The test trials simulated again with safe stop (predicted variance, w = {w_cell}): the arm brakes to rest within the joint acceleration limits when the one-step abnormality score stays above a_th,2(alpha) for task.safe_stop_after_s = {} s, or while the tracker has lost the worker, and resumes after task.safe_resume_after_s = {} s of normal score. Trials with a stop: regular {sr}/{nr}, irregular {si}/{ni}. Smallest end-point distance on irregular trials with safe stop: {} m.",
        tp.safe_stop_after_s, tp.safe_resume_after_s, fmt_opt(ss_min.is_finite().then_some(ss_min), 4)
    ))?;

    // Modes against each other on the test trials at the cell's w.
    let mut modes: Vec<String> = run
        .sims
        .iter()
        .filter(|r| r.group != "learning" && r.group != "sweep" && r.w == w_cell)
        .map(|r| r.avoidance.clone())
        .collect();
    modes.sort();
    modes.dedup();
    let mut mt = Table::new(&[
        "mode",
        "trials",
        "min_end_distance_irregular_m",
        "mean_min_end_distance_irregular_m",
        "min_elbow_distance_irregular_m",
        "time_below_separation_s",
        "mean_waiting_regular_s",
        "unfinished_deliveries",
        "findings",
    ]);
    for m in &modes {
        let rs: Vec<&SimRow> = run
            .sims
            .iter()
            .filter(|r| {
                r.group != "learning" && r.group != "sweep" && r.w == w_cell && &r.avoidance == m
            })
            .collect();
        let irr: Vec<&&SimRow> = rs.iter().filter(|r| r.irregular).collect();
        let dmin = irr
            .iter()
            .map(|r| r.min_end())
            .fold(f64::INFINITY, f64::min);
        let emin = irr
            .iter()
            .flat_map(|r| r.segments.iter().map(|g| g.min_elbow))
            .fold(f64::INFINITY, f64::min);
        let below: f64 = rs
            .iter()
            .flat_map(|r| r.segments.iter().map(|g| g.below_s))
            .sum();
        let nf: usize = rs
            .iter()
            .map(|r| {
                finding_count
                    .get(r.sim_file.as_path())
                    .copied()
                    .unwrap_or(0)
            })
            .sum();
        mt.push(vec![
            m.clone(),
            rs.len().to_string(),
            fmt_opt(dmin.is_finite().then_some(dmin), 4),
            fmt_opt(mean(irr.iter().map(|r| r.min_end())), 4),
            fmt_opt(emin.is_finite().then_some(emin), 4),
            format!("{below:.3}"),
            fmt_opt(
                mean(
                    rs.iter()
                        .filter(|r| !r.irregular)
                        .flat_map(|r| r.segments.iter().filter_map(|g| g.waiting_s)),
                ),
                3,
            ),
            rs.iter()
                .map(|r| r.segments.iter().filter(|g| g.waiting_s.is_none()).count())
                .sum::<usize>()
                .to_string(),
            nf.to_string(),
        ]);
    }
    o.table("modes", "Avoidance modes on the test trials", &mt, &format!("The test trials (regular and irregular) with the last snapshot at w = {w_cell}: the paper's predicted variance (soft cost), its constant-variance baseline, and beyond the paper: safe stop, a minimum-separation constraint of task.min_separation_m on the predicted mean (stiff hinge), and two extra potential points per link. Findings: intervals below {min_sep} m while the robot moves."))?;

    // Solver statistics.
    let mut sv = Table::new(&[
        "participant",
        "group",
        "avoidance",
        "w",
        "trials",
        "solves",
        "converged_fraction",
        "iterations_mean",
        "iterations_max",
        "cold_won",
    ]);
    let mut keys: Vec<(String, String, String, String)> = run
        .sims
        .iter()
        .map(|r| {
            (
                r.participant.clone(),
                r.group.clone(),
                r.avoidance.clone(),
                format!("{}", r.w),
            )
        })
        .collect();
    keys.sort();
    keys.dedup();
    for k in keys {
        let rs: Vec<&SimRow> = run
            .sims
            .iter()
            .filter(|r| {
                (
                    r.participant.as_str(),
                    r.group.as_str(),
                    r.avoidance.as_str(),
                ) == (k.0.as_str(), k.1.as_str(), k.2.as_str())
                    && format!("{}", r.w) == k.3
            })
            .collect();
        let solves: u64 = rs.iter().map(|r| r.solves).sum();
        let conv: u64 = rs.iter().map(|r| r.converged).sum();
        let it = mean(rs.iter().map(|r| r.iterations_mean));
        sv.push(vec![
            k.0,
            k.1,
            k.2,
            k.3,
            rs.len().to_string(),
            solves.to_string(),
            format!("{:.4}", conv as f64 / solves.max(1) as f64),
            fmt_opt(it, 2),
            rs.iter()
                .map(|r| r.iterations_max)
                .max()
                .unwrap_or(0)
                .to_string(),
            rs.iter().map(|r| r.cold_won).sum::<u64>().to_string(),
        ]);
    }
    o.table("solver", "Solver statistics", &sv, "Receding-horizon solves of the closed-loop simulations: how many ended by a convergence rule, Newton iterations, and how often a basin-guard candidate (cold or inverse-kinematics start) beat the warm start.")?;

    // Separation time and contacts per delivery.
    let mut ct = Table::new(&[
        "participant",
        "trial",
        "label",
        "avoidance",
        "w",
        "segment",
        "min_distance_end_m",
        "min_distance_elbow_m",
        "min_distance_links_m",
        "time_below_separation_s",
        "contacts",
    ]);
    for r in run.sims.iter().filter(|r| r.group == "test") {
        for g in &r.segments {
            ct.push(vec![
                r.participant.clone(),
                r.trial.to_string(),
                if r.irregular { "irregular" } else { "regular" }.into(),
                r.avoidance.clone(),
                format!("{}", r.w),
                format!("{} -> {}", g.from, g.to),
                format!("{:.4}", g.min_end),
                format!("{:.4}", g.min_elbow),
                format!("{:.4}", g.min_links),
                format!("{:.3}", g.below_s),
                g.contacts.to_string(),
            ]);
        }
    }
    o.table("separation", "Separation per delivery (test trials)", &ct, &format!("Minimum end-point, elbow and link-point (1/3 and 2/3 along each link) distance to the worker during each delivery movement, time below {min_sep} m (end point or elbow), contacts (entries into the worker's {} m body radius).", tp.body_radius_m))?;

    // index.html.
    // Sorted keys, as the file is written.
    let prov = serde_json::to_string_pretty(&serde_json::to_value(&run.doc)?)?;
    let verdict = if sep_pass && wait_pass {
        "PASS"
    } else {
        "FAIL"
    };
    let html = format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n{csp}\n<title>coworker safety review: {title}</title>\n<style>\nbody{{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}}\ntable{{border-collapse:collapse;margin:0.5em 0 1.5em;font-size:13px}}\nth,td{{border:1px solid #ccc;padding:3px 7px;text-align:left}}\nth{{background:#f0f0f0}}\nfigure{{margin:1em 0}}\n.verdict{{font-size:1.4em;font-weight:bold}}\npre{{background:#f7f7f7;padding:1em;overflow:auto;font-size:12px}}\n</style>\n</head>\n<body>\n<h1>coworker safety review: {title}</h1>\n<p class=\"verdict\">Overall: {verdict}</p>\n<p>Written by {by}. Every number below is read from the run directory's versioned files; the tables are also in <code>tables/</code> (CSV, Markdown, Parquet) and the plots in <code>plots/</code> (SVG and PNG).</p>\n<h2>Definitions</h2>\n<ul>\n<li><b>Waiting time</b>: from the worker's arrival at the next working position (eq. 3 holds on the observed position) to the end of the robot's delivery movement (end point within {tol} m of the eq. 43 target and slower than {rest} m/s); 0 when the robot is there first.</li>\n<li><b>Minimum distance</b>: between the robot's end point (also the elbow) and the worker's observed position during the delivery movement.</li>\n<li><b>Separation finding</b>: an interval where the end point or elbow is closer than {sep} m to the worker while the robot moves.</li>\n<li><b>Missed delivery</b>: the worker reached a later working position before the delivery ended (no waiting time).</li>\n<li><b>Abnormality score</b>: squared Mahalanobis distance of the observed position under the one-step-ahead prediction.</li>\n<li><b>Predicted / constant variance</b>: the planner's potential uses the predictor's covariance, or Sigma_const = ({sc} m)^2 I on the predicted mean (the paper's baseline).</li>\n</ul>\n{body}\n<h2>What was run</h2>\n<pre>{prov}</pre>\n<script>{script}</script>\n</body>\n</html>\n",
        title = escape_html(&run.dir.display().to_string()),
        by = escape_html(crate::WRITTEN_BY),
        tol = tp.target_tolerance_m,
        rest = tp.rest_speed_m_s,
        sep = min_sep,
        sc = run.cell.params().planner.sigma_const_m,
        body = o.html,
        prov = escape_html(&prov),
        script = PAGE_SCRIPT,
        csp = csp_meta(PAGE_SCRIPT),
    );
    crate::io::atomic::write_file(&out_dir.join("index.html"), html.as_bytes())?;
    crate::io::atomic::write_file(&out_dir.join("report.md"), o.md.as_bytes())?;
    let index = out_dir.join("index.html");
    a.lines
        .out(&format!("report written to {}", index.display()));
    Ok(ReportSummary {
        verdict,
        requirements: pf,
        headline: hl,
        index,
        outcome: Outcome::Ok,
    })
}

#[cfg(test)]
mod tests {
    use super::{censored_waits, Seg};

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
            let run = super::load(dir).unwrap_or_else(|e| panic!("v{v}: {e:#}"));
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
