//! A run's per-trial tables, hive-partitioned so DuckDB, polars, pyarrow and
//! Spark read a whole run (or a directory of shards) as one table:
//! `DIR/deliveries/participant=A/trial=03/part.parquet` (every simulated
//! delivery of the trial: group, avoidance, w, the delivery's times,
//! distances and cause), `DIR/prediction/participant=A/trial=10/part.parquet`
//! (each method's accuracy on a test trial) and
//! `DIR/learning/participant=A/trial=03/part.parquet` (the learning curve's
//! row). The key columns `participant` and `trial` are in the path only; the
//! trial is written with two digits, which readers infer as an integer
//! (pass `hive_types = {'participant': VARCHAR, 'trial': VARCHAR}` to DuckDB
//! for the exact strings). Written from the run's own files, read through
//! the same types that wrote them.

use super::files::{
    read_json, LearningCurve, PredictMetrics, SimulateSummary, CURVE_FORMAT, CURVE_SCHEMA,
    METRICS_FORMAT, METRICS_SCHEMA, SUMMARY_FORMAT, SUMMARY_SCHEMA,
};
use crate::io::table::write_parquet;
use crate::io::untrusted::out_path;
use anyhow::{Context, Result};
use polars::prelude::Column;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Format of the partitioned tables.
pub const PARTS_FORMAT: &str = "coworker.run-table";
/// Their schema version.
pub const PARTS_SCHEMA: u32 = 1;

/// The tables a run partitions.
pub const TABLES: [&str; 3] = ["deliveries", "prediction", "learning"];

#[derive(Default)]
struct Deliveries {
    group: Vec<String>,
    avoidance: Vec<String>,
    w: Vec<f64>,
    label: Vec<String>,
    safe_stop: Vec<bool>,
    separation_m: Vec<Option<f64>>,
    link_points: Vec<u32>,
    sigma_const_m: Vec<Option<f64>>,
    delivery: Vec<u32>,
    from: Vec<String>,
    to: Vec<String>,
    started_s: Vec<f64>,
    worker_arrived_s: Vec<Option<f64>>,
    robot_reached_s: Vec<Option<f64>>,
    waiting_s: Vec<Option<f64>>,
    min_distance_end_m: Vec<f64>,
    min_distance_end_walking_m: Vec<Option<f64>>,
    min_distance_elbow_m: Vec<f64>,
    time_below_separation_s: Vec<f64>,
    contacts: Vec<u32>,
    missed: Vec<bool>,
    cause: Vec<Option<String>>,
    min_motion_s: Vec<Option<f64>>,
}

impl Deliveries {
    fn columns(self) -> Vec<Column> {
        vec![
            Column::new("group".into(), self.group),
            Column::new("avoidance".into(), self.avoidance),
            Column::new("w".into(), self.w),
            Column::new("label".into(), self.label),
            Column::new("safe_stop".into(), self.safe_stop),
            Column::new("separation_m".into(), self.separation_m),
            Column::new("link_points".into(), self.link_points),
            Column::new("sigma_const_m".into(), self.sigma_const_m),
            Column::new("delivery".into(), self.delivery),
            Column::new("from".into(), self.from),
            Column::new("to".into(), self.to),
            Column::new("started_s".into(), self.started_s),
            Column::new("worker_arrived_s".into(), self.worker_arrived_s),
            Column::new("robot_reached_s".into(), self.robot_reached_s),
            Column::new("waiting_s".into(), self.waiting_s),
            Column::new("min_distance_end_m".into(), self.min_distance_end_m),
            Column::new(
                "min_distance_end_walking_m".into(),
                self.min_distance_end_walking_m,
            ),
            Column::new("min_distance_elbow_m".into(), self.min_distance_elbow_m),
            Column::new(
                "time_below_separation_s".into(),
                self.time_below_separation_s,
            ),
            Column::new("contacts".into(), self.contacts),
            Column::new("missed".into(), self.missed),
            Column::new("cause".into(), self.cause),
            Column::new("min_motion_s".into(), self.min_motion_s),
        ]
    }
}

/// The simulate summaries under `sim_dir` (recursively, in path order) with
/// the group each belongs to (`learning`, `test`, `sweep`, ...).
fn summaries(sim_dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let mut files = Vec::new();
    super::report::data::find_files(sim_dir, "simulate-summary.json", &mut files)?;
    Ok(files
        .into_iter()
        .map(|p| {
            let group = p
                .strip_prefix(sim_dir)
                .unwrap_or(&p)
                .components()
                .next()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .unwrap_or_default();
            (group, p)
        })
        .collect())
}

fn part_path(run_dir: &Path, table: &str, participant: &str, trial: u32) -> Result<PathBuf> {
    Ok(out_path(
        run_dir,
        &[
            table,
            &format!("participant={participant}"),
            &format!("trial={trial:02}"),
            "part.parquet",
        ],
    )?)
}

/// Removes a participant's partitions of every table (before they are
/// written again, so a trial no longer simulated leaves none behind).
fn clear(run_dir: &Path, participant: &str) -> Result<()> {
    for t in TABLES {
        let d = out_path(run_dir, &[t, &format!("participant={participant}")])?;
        if d.is_dir() {
            std::fs::remove_dir_all(&d).with_context(|| format!("removing {}", d.display()))?;
        }
    }
    Ok(())
}

/// Writes `participant`'s partitions of every table from its files in the
/// run directory; returns how many partition files were written.
/// `trials` maps the participant's recordings (as the manifest names them)
/// to their trial indices.
pub fn write_participant(
    run_dir: &Path,
    participant: &str,
    trials: &BTreeMap<String, u32>,
    run_id: &str,
) -> Result<usize> {
    clear(run_dir, participant)?;
    let prov = serde_json::json!({
        "command": "coworker run",
        "run_id": run_id,
        "participant": participant,
    })
    .to_string();
    let mut written = 0;
    // Deliveries, per trial over every group, mode and w.
    let mut per_trial: BTreeMap<u32, Deliveries> = BTreeMap::new();
    let sim_dir = out_path(run_dir, &["sim", participant])?;
    if sim_dir.is_dir() {
        for (group, path) in summaries(&sim_dir)? {
            let s: SimulateSummary = read_json(&path, SUMMARY_FORMAT, SUMMARY_SCHEMA)?;
            for r in s.runs.iter().filter(|r| r.participant == participant) {
                let d = per_trial.entry(r.trial).or_default();
                for (i, seg) in r.segments.iter().enumerate() {
                    d.group.push(group.clone());
                    d.avoidance.push(r.avoidance.clone());
                    d.w.push(r.w);
                    d.label.push(label_name(r.label).into());
                    d.safe_stop.push(r.safe_stop);
                    d.separation_m.push(r.separation_m);
                    d.link_points.push(r.link_points as u32);
                    d.sigma_const_m.push(r.sigma_const_m);
                    d.delivery.push(i as u32 + 1);
                    d.from.push(seg.from.clone());
                    d.to.push(seg.to.clone());
                    d.started_s.push(seg.started_s);
                    d.worker_arrived_s.push(seg.worker_arrived_s);
                    d.robot_reached_s.push(seg.robot_reached_s);
                    d.waiting_s.push(seg.waiting_s);
                    d.min_distance_end_m.push(seg.min_distance_end_m);
                    d.min_distance_end_walking_m
                        .push(seg.min_distance_end_walking_m);
                    d.min_distance_elbow_m.push(seg.min_distance_elbow_m);
                    d.time_below_separation_s.push(seg.time_below_separation_s);
                    d.contacts.push(seg.contacts);
                    d.missed.push(seg.missed);
                    d.cause.push(seg.cause.clone());
                    d.min_motion_s.push(seg.min_motion_s);
                }
            }
        }
    }
    for (trial, d) in per_trial {
        let path = part_path(run_dir, "deliveries", participant, trial)?;
        write_parquet(&path, d.columns(), PARTS_FORMAT, PARTS_SCHEMA, &prov)?;
        written += 1;
    }
    // Prediction accuracy, per test trial and method.
    let metrics = out_path(run_dir, &["predict", participant, "metrics.json"])?;
    if metrics.is_file() {
        let m: PredictMetrics = read_json(&metrics, METRICS_FORMAT, METRICS_SCHEMA)?;
        let mut per_trial: BTreeMap<u32, Vec<&super::files::MetricsRow>> = BTreeMap::new();
        for r in &m.rows {
            // Per-trial rows name the recording as the manifest does.
            let Some(&t) = trials.get(&r.trial).filter(|_| r.label.is_some()) else {
                continue;
            };
            per_trial.entry(t).or_default().push(r);
        }
        for (trial, rows) in per_trial {
            let f = |g: fn(&crate::predict::model::Metrics) -> f64| -> Vec<f64> {
                rows.iter().map(|r| g(&r.metrics)).collect()
            };
            let cols = vec![
                Column::new(
                    "label".into(),
                    rows.iter()
                        .map(|r| r.label.map(label_name).unwrap_or_default().to_string())
                        .collect::<Vec<_>>(),
                ),
                Column::new(
                    "method".into(),
                    rows.iter().map(|r| r.method.clone()).collect::<Vec<_>>(),
                ),
                Column::new(
                    "anchors".into(),
                    rows.iter().map(|r| r.metrics.anchors).collect::<Vec<_>>(),
                ),
                Column::new("ade_0_5s_m".into(), f(|m| m.ade_0_5s)),
                Column::new("ade_1s_m".into(), f(|m| m.ade_1s)),
                Column::new("ade_2s_m".into(), f(|m| m.ade_2s)),
                Column::new("fde_0_5s_m".into(), f(|m| m.fde_0_5s)),
                Column::new("fde_1s_m".into(), f(|m| m.fde_1s)),
                Column::new("fde_2s_m".into(), f(|m| m.fde_2s)),
                Column::new("mean_nll".into(), f(|m| m.mean_nll)),
                Column::new("median_nll".into(), f(|m| m.median_nll)),
                Column::new("cov50_1s".into(), f(|m| m.cov50_1s)),
                Column::new("cov90_1s".into(), f(|m| m.cov90_1s)),
                Column::new("cov95_1s".into(), f(|m| m.cov95_1s)),
                Column::new("cov95_2s".into(), f(|m| m.cov95_2s)),
            ];
            let path = part_path(run_dir, "prediction", participant, trial)?;
            write_parquet(&path, cols, PARTS_FORMAT, PARTS_SCHEMA, &prov)?;
            written += 1;
        }
    }
    // The learning curve, per learning trial.
    let curve = out_path(run_dir, &["models", participant, "learning_curve.json"])?;
    if curve.is_file() {
        let c: LearningCurve = read_json(&curve, CURVE_FORMAT, CURVE_SCHEMA)?;
        for r in &c.rows {
            let cols = vec![
                Column::new("learner".into(), [c.learner.name()]),
                Column::new("k".into(), [r.k]),
                Column::new("components".into(), [r.components as u64]),
                Column::new("added".into(), [r.added as u64]),
                Column::new("deleted".into(), [r.deleted as u64]),
                Column::new("eta".into(), [r.eta]),
                Column::new("joint_samples".into(), [r.joint_samples as u64]),
                Column::new("prequential_joint_ll".into(), [r.prequential_joint_ll]),
                Column::new("prequential_ade_1s_m".into(), [r.prequential_ade_1s_m]),
                Column::new("prequential_ade_2s_m".into(), [r.prequential_ade_2s_m]),
                Column::new("prequential_median_nll".into(), [r.prequential_median_nll]),
                Column::new(
                    "prequential_coverage95_1s".into(),
                    [r.prequential_coverage95_1s],
                ),
            ];
            let path = part_path(run_dir, "learning", participant, r.trial)?;
            write_parquet(&path, cols, PARTS_FORMAT, PARTS_SCHEMA, &prov)?;
            written += 1;
        }
    }
    Ok(written)
}

fn label_name(l: crate::io::manifest::Label) -> &'static str {
    match l {
        crate::io::manifest::Label::Regular => "regular",
        crate::io::manifest::Label::Irregular => "irregular",
    }
}
