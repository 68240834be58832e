//! The versioned JSON files the stages write and the report reads, as typed
//! structs: `run.json` ([`RunDoc`]), `learning_curve.json`
//! ([`LearningCurve`]), `metrics.json` ([`PredictMetrics`]),
//! `simulate-summary.json` ([`SimulateSummary`]) and `plan-summary.json`
//! ([`PlanSummary`]). A stage writes through these types and the report
//! reads back through the same ones, so a renamed field is a compile error.
//!
//! Every file is an object with `format`, `schema_version` and
//! `written_by`; keys are written in sorted order (pretty-printed), so a
//! file's bytes depend only on its values. Fields that older schemas lack
//! read as documented defaults; a number written as `null` (a non-finite
//! value) reads back as the value it stood for (infinity for a minimum
//! distance that never got a sample, NaN for an undefined mean).

use crate::cell::CellParams;
use crate::io::manifest::{InputRef, Label};
use crate::predict::model::Metrics;
use crate::predict::online::Detection;
use anyhow::{bail, Context, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize};
use std::path::Path;

/// Format name of `run.json`.
pub const RUN_FORMAT: &str = "coworker.run";
/// Schema version of `run.json` (2: the cell's `parameters` gained
/// `predictor.gmr_frame`; 3: `sensor.max_array_len` and the optional
/// `sensor.worker`, `person_id`, `person_id_divisor`, `person`; 4: `learner`
/// and `predictor.input_smoothing_steps`; older files are still read, the
/// new keys at their defaults, `learner` as `paper`: Alg. 2 made their models).
pub const RUN_SCHEMA: u32 = 4;
/// Format name of `learning_curve.json`.
pub const CURVE_FORMAT: &str = "coworker.learning-curve";
/// Schema version of `learning_curve.json` (2: `learner`; a version 1 file
/// was learned by Alg. 2 and reads as `paper`).
pub const CURVE_SCHEMA: u32 = 2;
/// Format name of `metrics.json`.
pub const METRICS_FORMAT: &str = "coworker.predict-metrics";
/// Schema version of `metrics.json`.
pub const METRICS_SCHEMA: u32 = 2;
/// Format name of `simulate-summary.json`.
pub const SUMMARY_FORMAT: &str = "coworker.simulate-summary";
/// Schema version of `simulate-summary.json`. 2 added each run's
/// `sigma_const_m` (constant-variance runs) and `sigma_const_from` (`cell`,
/// `option` or `matched`); schema-1 files lack both and read as the cell's
/// Sigma_const. 3 added each segment's `min_distance_end_walking_m` (the end
/// point's minimum distance before the worker's arrival; null when there was
/// no walk phase); older files lack it and read as None. 4 added each
/// segment's `cause` (why it did not finish, `sim::cause`; null when it
/// did) and `min_motion_s` (the time-optimal movement from the delivery's
/// start); older files lack both and read as None.
pub const SUMMARY_SCHEMA: u32 = 4;
/// Format name of `plan-summary.json`.
pub const PLAN_SUMMARY_FORMAT: &str = "coworker.plan-summary";
/// Schema version of `plan-summary.json`.
pub const PLAN_SUMMARY_SCHEMA: u32 = 1;

/// The fields every versioned file starts with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// The file kind, e.g. `coworker.run`.
    pub format: String,
    /// Its schema version.
    pub schema_version: u32,
    /// `coworker <version>`.
    pub written_by: String,
}

impl Header {
    /// The header of a file this coworker writes.
    pub fn new(format: &str, schema_version: u32) -> Self {
        Self {
            format: format.into(),
            schema_version,
            written_by: crate::WRITTEN_BY.into(),
        }
    }
}

/// Writes `doc` pretty-printed with sorted keys, atomically.
pub fn write_json<T: Serialize>(path: &Path, doc: &T) -> Result<()> {
    // Through a Value: its maps are sorted, so the key order does not
    // depend on the field order of the structs.
    let v = serde_json::to_value(doc).with_context(|| format!("encoding {}", path.display()))?;
    crate::io::atomic::write_file(path, serde_json::to_string_pretty(&v)?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// Reads a versioned JSON file, refusing another format, a schema before 1
/// or a newer schema than `max_schema`; a field of the wrong type or
/// missing is an error naming the file, the line and the column.
pub fn read_json<T: DeserializeOwned>(path: &Path, format: &str, max_schema: u32) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    #[derive(Deserialize)]
    struct Probe {
        #[serde(default)]
        format: String,
        #[serde(default)]
        schema_version: u64,
    }
    let probe: Probe =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    if probe.format != format {
        bail!(
            "{}: format is {:?}, expected {format:?}",
            path.display(),
            probe.format
        );
    }
    let sv = probe.schema_version;
    if sv < 1 {
        bail!(
            "{}: schema_version is missing or 0: written before schema 1, the oldest this coworker reads",
            path.display()
        );
    }
    if sv > u64::from(max_schema) {
        bail!(
            "{}: schema_version {sv} is newer than this coworker reads ({max_schema}); upgrade coworker",
            path.display()
        );
    }
    serde_json::from_str(&text).with_context(|| format!("{}: {format} schema {sv}", path.display()))
}

/// `null` (a non-finite number as written) reads as +infinity.
fn inf_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
}

/// `null` reads as NaN.
pub(crate) fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// `run.json`: what `run` ran, for the report and for reruns.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunDoc {
    /// Format, schema, writer.
    #[serde(flatten)]
    pub header: Header,
    /// Always `coworker run`.
    pub command: String,
    /// The dataset directory as given.
    pub dataset: String,
    /// The dataset's manifest.
    pub manifest: InputRef,
    /// The cell file the run used (its path as given).
    pub cell: InputRef,
    /// Seed of the learning stage.
    pub seed: u64,
    /// The online learner after each participant's first trial (schema 4).
    #[serde(default = "crate::predict::model::Learner::paper")]
    pub learner: crate::predict::model::Learner,
    /// The cell's w.
    pub w: f64,
    /// The sweep's other weights.
    pub sweep: Vec<f64>,
    /// Participants, in manifest order.
    pub participants: Vec<String>,
    /// Each participant's last snapshot.
    pub models: Vec<ModelRef>,
    /// The cell's parameters as run.
    pub parameters: CellParams,
    /// The stage directories.
    pub stages: Stages,
}

/// A participant's last snapshot in `run.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelRef {
    /// The participant.
    pub participant: String,
    /// The snapshot, relative to the run directory.
    pub snapshot: InputRef,
    /// The trials it learned, relative to the dataset.
    pub trials_learned: Vec<String>,
}

/// The stage directories of a run, relative to it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Stages {
    /// Model snapshots.
    pub learn: String,
    /// Prediction trajectories and metrics.
    pub predict: String,
    /// Closed-loop simulations.
    pub simulate: String,
    /// The report.
    pub report: String,
}

/// `learning_curve.json`: one participant's learning trial by trial.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LearningCurve {
    /// Format, schema, writer.
    #[serde(flatten)]
    pub header: Header,
    /// The participant.
    pub participant: String,
    /// The online learner that made the models (schema 2).
    #[serde(default)]
    pub learner: crate::predict::model::Learner,
    /// One row per learning trial.
    pub rows: Vec<CurveRow>,
}

/// One learning trial of a [`LearningCurve`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CurveRow {
    /// Trial index.
    pub trial: u32,
    /// Trials learned so far.
    pub k: u64,
    /// GMR units after the update.
    pub components: usize,
    /// Units added by the update.
    pub added: usize,
    /// Units deleted by the update.
    pub deleted: usize,
    /// The update's learning rate.
    pub eta: f64,
    /// Joint samples of the trial.
    pub joint_samples: usize,
    /// The trial predicted before the update: joint log-likelihood per sample.
    pub prequential_joint_ll: Option<f64>,
    /// ADE at 1 s, m.
    pub prequential_ade_1s_m: Option<f64>,
    /// ADE at 2 s, m.
    pub prequential_ade_2s_m: Option<f64>,
    /// Median NLL, nats.
    pub prequential_median_nll: Option<f64>,
    /// 95 % ellipse coverage at 1 s.
    pub prequential_coverage95_1s: Option<f64>,
}

/// `metrics.json`: prediction accuracy per trial and method, and over all trials.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PredictMetrics {
    /// Format, schema, writer.
    #[serde(flatten)]
    pub header: Header,
    /// The snapshot evaluated.
    pub model: InputRef,
    /// The fair baselines as fitted on the model's learned trials (none for
    /// a snapshot without any).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub baselines: Option<BaselineParams>,
    /// Per trial and method, then per method over all trials (`trial` = `all`).
    pub rows: Vec<MetricsRow>,
}

/// The fitted parameters of `predict`'s fair baselines.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BaselineParams {
    /// `cv_window`: the least-squares window, samples.
    pub cv_window_samples: usize,
    /// The same in seconds.
    pub cv_window_s: f64,
    /// Where it extrapolates from.
    pub cv_window_anchor: crate::predict::baselines::Anchor,
    /// `kalman_cv`: white-noise acceleration spectral density, m^2/s^3.
    pub kalman_q_m2_s3: f64,
    /// Its measurement standard deviation, m.
    pub kalman_r_m: f64,
}

/// One row of [`PredictMetrics`]. A per-trial row carries its label, the
/// causal run's task detection and abnormality (null for the other
/// methods); an `all` row only the metrics.
#[derive(Debug, Clone, Deserialize)]
pub struct MetricsRow {
    /// The recording (relative to the dataset), or `all`.
    pub trial: String,
    /// The trial's label (None on `all` rows).
    #[serde(default)]
    pub label: Option<Label>,
    /// `gmr_<mode>`, `untrained`, `constant_velocity` (two samples),
    /// `cv_window` or `kalman_cv`.
    pub method: String,
    /// Accuracy and calibration.
    pub metrics: Metrics,
    /// Task detection of the causal run.
    #[serde(default)]
    pub detection: Option<Detection>,
    /// One-step abnormality score of the causal run.
    #[serde(default)]
    pub abnormality_h1: Option<Abnormality>,
}

impl Serialize for MetricsRow {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let per_trial = self.label.is_some();
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("trial", &self.trial)?;
        if per_trial {
            m.serialize_entry("label", &self.label)?;
        }
        m.serialize_entry("method", &self.method)?;
        m.serialize_entry("metrics", &self.metrics)?;
        if per_trial {
            m.serialize_entry("detection", &self.detection)?;
            m.serialize_entry("abnormality_h1", &self.abnormality_h1)?;
        }
        m.end()
    }
}

/// The one-step abnormality score of a trial (squared Mahalanobis distance).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Abnormality {
    /// Largest score.
    #[serde(deserialize_with = "nan_if_null")]
    pub max: f64,
    /// Mean score.
    #[serde(deserialize_with = "nan_if_null")]
    pub mean: f64,
    /// Fraction of steps above a_th,2(alpha).
    #[serde(deserialize_with = "nan_if_null")]
    pub fraction_above: f64,
}

/// `simulate-summary.json`: every simulated trial of one `simulate` call.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SimulateSummary {
    /// Format, schema, writer.
    #[serde(flatten)]
    pub header: Header,
    /// The snapshot simulated.
    pub model: InputRef,
    /// Trials the snapshot learned.
    pub model_trials_seen: usize,
    /// One per (mode, w, trial), in job order.
    pub runs: Vec<SimRunRecord>,
}

/// One simulated trial of a [`SimulateSummary`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SimRunRecord {
    /// `predicted`, `constant-variance` or `none`.
    pub avoidance: String,
    /// Weight of the potential.
    #[serde(deserialize_with = "nan_if_null")]
    pub w: f64,
    /// The participant.
    pub participant: String,
    /// Trial index.
    pub trial: u32,
    /// Regular or irregular.
    pub label: Label,
    /// The recording, relative to the dataset.
    pub recording: String,
    /// The state file, relative to the summary's directory.
    pub sim_file: String,
    /// The Foxglove replay, relative to the summary's directory, if written.
    pub viz_file: Option<String>,
    /// Deliveries.
    pub deliveries: usize,
    /// Deliveries without a waiting time.
    pub unfinished: usize,
    /// Receding-horizon solves.
    pub solves: u64,
    /// Solves that ended by a convergence rule.
    pub converged: u64,
    /// Mean iterations per solve.
    #[serde(deserialize_with = "nan_if_null")]
    pub iterations_mean: f64,
    /// Most iterations of one solve.
    pub iterations_max: u32,
    /// Solves a basin-guard candidate won.
    pub cold_won: u64,
    /// Control steps with a joint limit active.
    pub joint_limit_steps: u64,
    /// Control steps with a torque limit active.
    pub torque_limit_steps: u64,
    /// Mean solve wall time, ms (with `--timings` only).
    pub solve_wall_mean_ms: Option<f64>,
    /// Longest solve, ms (with `--timings` only).
    pub solve_wall_max_ms: Option<f64>,
    /// Each delivery.
    pub segments: Vec<SegmentRecord>,
    /// Run with safe stop.
    pub safe_stop: bool,
    /// The minimum-separation constraint, m, if run with one.
    pub separation_m: Option<f64>,
    /// Interior potential points per link.
    pub link_points: usize,
    /// Sigma_const of a constant-variance run, m (schema 2).
    #[serde(default)]
    pub sigma_const_m: Option<f64>,
    /// Where Sigma_const came from: `cell`, `option` or `matched` (schema 2;
    /// empty in older files).
    #[serde(default)]
    pub sigma_const_from: String,
    /// Each safe stop.
    pub safe_stops: Vec<SafeStopRecord>,
}

/// One delivery of a [`SimRunRecord`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SegmentRecord {
    /// The position the worker left.
    pub from: String,
    /// The position delivered to.
    pub to: String,
    /// When the delivery started, s.
    #[serde(deserialize_with = "nan_if_null")]
    pub started_s: f64,
    /// When the worker arrived at `to`, s.
    pub worker_arrived_s: Option<f64>,
    /// When the robot finished the delivery, s.
    pub robot_reached_s: Option<f64>,
    /// Waiting time, s (None: missed or unfinished).
    pub waiting_s: Option<f64>,
    /// Minimum end-point distance to the worker while delivering, m.
    #[serde(deserialize_with = "inf_if_null")]
    pub min_distance_end_m: f64,
    /// Minimum elbow distance, m.
    #[serde(deserialize_with = "inf_if_null")]
    pub min_distance_elbow_m: f64,
    /// Minimum link-point distance, m.
    #[serde(deserialize_with = "inf_if_null")]
    pub min_distance_links_m: f64,
    /// Minimum end-point distance before the worker's arrival, m (schema 3;
    /// None without a walk phase or in older files).
    #[serde(default)]
    pub min_distance_end_walking_m: Option<f64>,
    /// Time below the cell's separation, s.
    #[serde(deserialize_with = "nan_if_null")]
    pub time_below_separation_s: f64,
    /// Entries into the worker's body radius.
    pub contacts: u32,
    /// The worker reached a later position first.
    pub missed: bool,
    /// Why the delivery did not finish (schema 4; None when it finished or
    /// in older files).
    #[serde(default)]
    pub cause: Option<String>,
    /// The time-optimal movement from the arm's state at the start, s
    /// (schema 4; None in older files).
    #[serde(default)]
    pub min_motion_s: Option<f64>,
}

/// One safe stop of a [`SimRunRecord`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SafeStopRecord {
    /// `abnormal` or `tracking_lost`.
    pub reason: String,
    /// When braking started, s.
    #[serde(deserialize_with = "nan_if_null")]
    pub start_s: f64,
    /// When the arm resumed, s.
    pub end_s: Option<f64>,
    /// When the arm was at rest, s.
    pub at_rest_s: Option<f64>,
    /// Largest score during the stop.
    pub max_score: Option<f64>,
}

/// `plan-summary.json`: every planned trial of one `plan` call.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlanSummary {
    /// Format, schema, writer.
    #[serde(flatten)]
    pub header: Header,
    /// The snapshot planned with.
    pub model: InputRef,
    /// The avoidance mode.
    pub avoidance: String,
    /// The solver.
    pub solver: String,
    /// One per trial.
    pub trials: Vec<PlanTrialRecord>,
}

/// One trial of a [`PlanSummary`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlanTrialRecord {
    /// The participant.
    pub participant: String,
    /// Trial index.
    pub trial: u32,
    /// Regular or irregular.
    pub label: Label,
    /// Solves.
    pub solves: usize,
    /// Solves that ended neither converged nor on the gradient rule.
    pub not_converged: usize,
    /// Median iterations per solve.
    pub iterations_median: Option<u32>,
    /// Most iterations of one solve.
    pub iterations_max: Option<u32>,
    /// Median solve wall time, ms (with timings only).
    pub wall_ms_median: Option<f64>,
    /// 99th-percentile solve wall time, ms (with timings only).
    pub wall_ms_p99: Option<f64>,
    /// Smallest planned end-point distance to the predicted worker, m.
    #[serde(deserialize_with = "inf_if_null")]
    pub min_planned_distance_m: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn golden(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/golden")
            .join(name)
    }

    /// Every golden of every schema reads through the typed structs, and
    /// writing what was read gives back the same values (the file's bytes
    /// for the current schema).
    #[test]
    fn goldens_read_and_round_trip() {
        for v in [1, 2, 3, 4] {
            let r: RunDoc = read_json(&golden(&format!("run-v{v}.json")), RUN_FORMAT, RUN_SCHEMA)
                .unwrap_or_else(|e| panic!("run v{v}: {e:#}"));
            assert_eq!(r.participants.len(), r.models.len());
        }
        for v in [1, 2, 3, 4] {
            let p = golden(&format!("simulate-summary-v{v}.json"));
            let s: SimulateSummary = read_json(&p, SUMMARY_FORMAT, SUMMARY_SCHEMA)
                .unwrap_or_else(|e| panic!("summary v{v}: {e:#}"));
            assert!(!s.runs.is_empty());
            let walks = s
                .runs
                .iter()
                .flat_map(|r| &r.segments)
                .filter(|g| g.min_distance_end_walking_m.is_some())
                .count();
            assert_eq!(walks > 0, v >= 3, "v{v}: {walks} walk minima");
            // Schema 4: every unfinished delivery has a cause, no finished one.
            for g in s.runs.iter().flat_map(|r| &r.segments) {
                assert_eq!(g.min_motion_s.is_some(), v >= 4, "v{v}");
                let want = v >= 4 && g.waiting_s.is_none();
                assert_eq!(g.cause.is_some(), want, "v{v}: {:?}", g.cause);
            }
            if v == 4 {
                let d = tempfile::tempdir().expect("tmp");
                let out = d.path().join("s.json");
                write_json(&out, &s).expect("write");
                let again = std::fs::read_to_string(&out).expect("read");
                let want = std::fs::read_to_string(&p).expect("read golden");
                assert_eq!(again.trim_end(), want.trim_end());
            }
        }
        let m: PredictMetrics = read_json(
            &golden("predict-metrics-v1.json"),
            METRICS_FORMAT,
            METRICS_SCHEMA,
        )
        .expect("metrics");
        let all: Vec<&MetricsRow> = m.rows.iter().filter(|r| r.trial == "all").collect();
        assert!(!all.is_empty() && all.iter().all(|r| r.label.is_none()));
        assert!(m.rows.iter().any(|r| r.abnormality_h1.is_some()));
        let c: LearningCurve = read_json(
            &golden("learning-curve-v1.json"),
            CURVE_FORMAT,
            CURVE_SCHEMA,
        )
        .expect("curve");
        assert!(c.rows[0].prequential_ade_1s_m.is_none());
        assert!(c.rows[1].prequential_ade_1s_m.is_some());
        let _: PlanSummary = read_json(
            &golden("plan-summary-v1.json"),
            PLAN_SUMMARY_FORMAT,
            PLAN_SUMMARY_SCHEMA,
        )
        .expect("plan summary");
    }

    /// An `all` row is written without label, detection and abnormality; a
    /// per-trial row with all three (null where not measured).
    #[test]
    fn metrics_rows_keep_their_two_shapes() {
        let m: PredictMetrics = read_json(
            &golden("predict-metrics-v1.json"),
            METRICS_FORMAT,
            METRICS_SCHEMA,
        )
        .expect("metrics");
        for r in &m.rows {
            let v = serde_json::to_value(r).expect("encode");
            let keys: Vec<&str> = v
                .as_object()
                .expect("object")
                .keys()
                .map(String::as_str)
                .collect();
            if r.trial == "all" {
                assert_eq!(keys, ["method", "metrics", "trial"]);
            } else {
                assert_eq!(
                    keys,
                    [
                        "abnormality_h1",
                        "detection",
                        "label",
                        "method",
                        "metrics",
                        "trial"
                    ]
                );
            }
        }
    }

    /// A missing or mistyped field names the file; another format and a
    /// newer schema are refused with what was found.
    #[test]
    fn bad_files_are_errors_naming_the_file() {
        let d = tempfile::tempdir().expect("tmp");
        let p = d.path().join("summary.json");
        let text = std::fs::read_to_string(golden("simulate-summary-v3.json")).expect("golden");
        std::fs::write(&p, text.replace("\"deliveries\"", "\"deliverys\"")).expect("write");
        let e = read_json::<SimulateSummary>(&p, SUMMARY_FORMAT, SUMMARY_SCHEMA)
            .expect_err("renamed field");
        let msg = format!("{e:#}");
        assert!(
            msg.contains("summary.json") && msg.contains("deliveries"),
            "{msg}"
        );
        let e = read_json::<SimulateSummary>(&p, RUN_FORMAT, RUN_SCHEMA).expect_err("format");
        assert!(
            format!("{e:#}").contains("expected \"coworker.run\""),
            "{e:#}"
        );
        std::fs::write(
            &p,
            text.replace("\"schema_version\": 3", "\"schema_version\": 9"),
        )
        .expect("write");
        let e =
            read_json::<SimulateSummary>(&p, SUMMARY_FORMAT, SUMMARY_SCHEMA).expect_err("newer");
        assert!(
            format!("{e:#}").contains("newer than this coworker reads"),
            "{e:#}"
        );
    }
}
