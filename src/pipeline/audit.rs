//! `audit`: what the recorded robot did near the recorded people. For each
//! recording: the robot's joints (`sensor.joint_topic`, JointState, joints
//! `arm.joint_names`) through the cell's forward kinematics, every person
//! the worker source names (`sensor.worker` with ids: every track, so a
//! second person walking past counts; the legacy worker topic: one track),
//! the separation and ISO/TS 15066 protective distance at every person
//! sample ([`crate::audit`]), and the runs where the separation is below
//! it. Outputs, hive-partitioned so DuckDB, polars, pyarrow and Spark read
//! a batch as one table: `DIR/series/<part>/part.parquet` (the time
//! series), `DIR/findings/<part>/part.parquet` and `findings.csv`, where
//! `<part>` is `participant=A/trial=03` for a dataset's trials and
//! `recording=<stem>` for bare recordings; `DIR/audit-summary.json` (per
//! recording: samples, minimum separation and when, time below
//! `task.min_separation_m`, findings, clock skew, robot gaps).

use super::shard::{key_of, partition, short, Lock, ShardSpec};
use super::{Lines, Outcome, Progress};
use crate::audit::deliveries::{self, Arrival, Delivery};
use crate::audit::{self, abnormal, Finding, Row, Setup};
use crate::cell::Cell;
use crate::io::model_file::ModelFile;
use crate::io::recording::{read_people, read_worker, ReadOptions};
use crate::io::table::write_parquet;
use crate::predict::arrival::delivery_target;
use crate::predict::model::Predictor;
use crate::predict::working::WorkingPositionModel;
use anyhow::{bail, Context, Result};
use polars::prelude::Column;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Format of the audit's Parquet tables and summary.
pub const AUDIT_FORMAT: &str = "coworker.audit";
/// Their schema version: 2 adds the deliveries (the `deliveries` table,
/// the summary's delivery and model fields, the series' `end_distance_m`);
/// version 1 files still read (the new summary fields empty).
pub const AUDIT_SCHEMA: u32 = 2;

/// `audit`'s parameters.
#[derive(Debug, Clone)]
pub struct Audit {
    /// Datasets (a directory with `manifest.toml`) and recordings.
    pub inputs: Vec<PathBuf>,
    /// The cell file (arm, joint names, SSM constants, worker source);
    /// default: the first dataset's `cell.toml`, else the built-in cell.
    pub cell: Option<PathBuf>,
    /// Output directory.
    pub out: PathBuf,
    /// Replace an existing audit there.
    pub force: bool,
    /// Who the worker is and which part to read.
    pub worker: super::WorkerFlags,
    /// A learned model snapshot: its working positions place the worker
    /// (eq. 3; else the cell's), and the worker's abnormality score and the
    /// safe stops the rule would have made are audited.
    pub model: Option<PathBuf>,
    /// Also write a Foxglove replay per recording
    /// (`DIR/viz/<partition>/audit.viz.mcap`).
    pub viz: bool,
    /// Read bag data files that lie outside the bag directory.
    pub allow_outside_paths: bool,
    /// Where the summary lines go.
    pub lines: Lines,
    /// This process's shard of the recordings (whole participants; bare
    /// recordings each on their own), [`ShardSpec::WHOLE`] for all.
    pub shard: ShardSpec,
}

/// Format of an audit shard's document (`shards/audit-shard-I-of-K.json`).
pub const AUDIT_SHARD_FORMAT: &str = "coworker.audit-shard";
/// Its schema version.
pub const AUDIT_SHARD_SCHEMA: u32 = 1;

/// What one shard of a sharded audit leaves: its part of the summary, and
/// where each of its recordings stands in the whole audit's order.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AuditShardDoc {
    /// Format, schema, writer.
    #[serde(flatten)]
    pub header: super::files::Header,
    /// The audit's identity: the inputs as given, the cell, the model and
    /// the flags (shards of one audit share it).
    pub audit_id: String,
    /// This shard's key: the identity, the code and its recordings'
    /// contents (a rerun with the same key does nothing).
    pub key: String,
    /// The inputs as given (for the command that reruns a shard).
    pub inputs: Vec<String>,
    /// `I/K`.
    pub shard: String,
    /// I.
    pub index: u32,
    /// K.
    pub count: u32,
    /// Every owner (participant, or `recording=<stem>`) in input order.
    pub all_owners: Vec<String>,
    /// Every shard's owners.
    pub partition: Vec<Vec<String>>,
    /// Each of this shard's recordings' position in the whole audit.
    pub order: Vec<usize>,
    /// `ok` or `warnings`.
    pub outcome: String,
    /// The summary of this shard's recordings.
    pub summary: AuditSummary,
}

/// The cell, the reading options and the model of an audit.
struct Ctx {
    cell: Cell,
    opts: ReadOptions,
    /// Eq. 3's working positions (the model's, else the cell's).
    working: WorkingPositionModel,
    /// The model, with `--model`.
    model: Option<(ModelFile, Predictor)>,
}

/// A person's id and samples (stamp ns, x, y).
type Track = (String, Vec<(i64, [f64; 2])>);

/// One recording to audit and its partition.
#[derive(Debug, Clone)]
struct Job {
    path: PathBuf,
    partition: Vec<String>,
    /// Whose it is, for sharding: the participant, or the bare recording's partition.
    owner: String,
}

/// The audit of one recording, as `audit-summary.json` lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingAudit {
    /// The recording.
    pub path: String,
    /// Its partition (`participant=A/trial=03`, `recording=<stem>`).
    pub partition: String,
    /// Person samples audited (the robot known at their time).
    pub samples: usize,
    /// Person samples without a robot sample near enough (outside the
    /// robot's span or in one of its gaps).
    pub samples_without_robot: usize,
    /// Persons tracked.
    pub persons: usize,
    /// The smallest separation, m (None without audited samples).
    pub min_separation_m: Option<f64>,
    /// Who and when (s from the recording's first person sample).
    pub min_separation_person: Option<String>,
    /// When, s from the first person sample.
    pub min_separation_t_s: Option<f64>,
    /// Time below `task.min_separation_m`, s (each sample below counts
    /// until the person's next sample).
    pub time_below_min_separation_s: f64,
    /// Runs of separation below S_p.
    pub findings: usize,
    /// The most negative separation - S_p, m.
    pub worst_margin_m: Option<f64>,
    /// Deliveries (visits of a person to a position with a target).
    #[serde(default)]
    pub deliveries: usize,
    /// Of them, missed (the person left before the robot arrived).
    #[serde(default)]
    pub missed_deliveries: usize,
    /// Mean waiting time over the served deliveries, s.
    #[serde(default)]
    pub waiting_mean_s: Option<f64>,
    /// Longest waiting time, s.
    #[serde(default)]
    pub waiting_max_s: Option<f64>,
    /// With `--model`: the safe stops the rule would have made.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub safe_stops: Vec<SafeStopRecord>,
    /// With `--model`: the largest abnormality score D_M^2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_abnormality_d2: Option<f64>,
    /// JointState messages read.
    pub robot_messages: usize,
    /// Median stamp - log time of the robot's messages, s.
    pub robot_clock_skew_s: f64,
    /// Everything the reader and the audit noticed (gaps, skew, truncation).
    pub notes: Vec<String>,
}

/// A safe stop the paper's future-work rule would have made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SafeStopRecord {
    /// The person whose score triggered it.
    pub person: String,
    /// Braking would have started, s from the first person sample.
    pub start_s: f64,
    /// Resumed, s (None: stopped at the end).
    pub end_s: Option<f64>,
    /// The largest score while stopped.
    pub max_d2: f64,
}

fn default_max_waiting() -> f64 {
    crate::cell::TaskParams::default().max_waiting_s
}

/// `audit-summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuditSummary {
    /// `coworker.audit-summary`.
    pub format: String,
    /// [`AUDIT_SCHEMA`].
    pub schema_version: u32,
    /// The SSM constants used, as the cell gives them.
    pub ssm: crate::cell::SsmParams,
    /// Body radius, m.
    pub body_radius_m: f64,
    /// `task.min_separation_m`.
    pub min_separation_m: f64,
    /// `task.max_waiting_s` (schema 2; a version 1 file reads the default).
    #[serde(default = "default_max_waiting")]
    pub max_waiting_s: f64,
    /// With a model: a_th,2(alpha), the score above which the safe-stop
    /// rule counts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub abnormality_threshold_d2: Option<f64>,
    /// The model snapshot used (`--model`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Per recording.
    pub recordings: Vec<RecordingAudit>,
}

fn jobs(inputs: &[PathBuf]) -> Result<Vec<Job>> {
    let mut out = Vec::new();
    for i in inputs {
        if i.is_dir() && i.join("manifest.toml").is_file() {
            let (m, file) = crate::io::manifest::Manifest::load(i)?;
            let root = file.parent().map(Path::to_path_buf).unwrap_or_default();
            for t in &m.trials {
                out.push(Job {
                    path: root.join(&t.path),
                    partition: vec![
                        format!("participant={}", t.participant),
                        format!("trial={:02}", t.index),
                    ],
                    owner: t.participant.clone(),
                });
            }
        } else {
            let stem = i
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "recording".into());
            let stem = stem
                .trim_end_matches(".mcap")
                .trim_end_matches(".bag")
                .trim_end_matches(".db3");
            let part = format!("recording={}", crate::report::html::slug(stem));
            out.push(Job {
                path: i.clone(),
                partition: vec![part.clone()],
                owner: part,
            });
        }
    }
    Ok(out)
}

/// Audits every input; `Warnings` when any recording has a finding or a note.
pub fn run(a: &Audit, bar: Progress) -> Result<Outcome> {
    let jobs = jobs(&a.inputs)?;
    if jobs.is_empty() {
        bail!("audit needs at least one recording or dataset");
    }
    let summary_path = a.out.join("audit-summary.json");
    let sharded = a.shard.count > 1;
    if summary_path.exists() && !a.force && !sharded {
        bail!(
            "{} already exists; pass --force to replace the audit there",
            summary_path.display()
        );
    }
    // Shards: whole owners (participants; a bare recording is its own),
    // balanced by recording count.
    let mut owners: Vec<(String, usize)> = Vec::new();
    for j in &jobs {
        match owners.iter_mut().find(|o| o.0 == j.owner) {
            Some(o) => o.1 += 1,
            None => owners.push((j.owner.clone(), 1)),
        }
    }
    let assignment = partition(&owners, a.shard.count);
    let mine_owners = assignment[a.shard.index as usize].clone();
    // Every recording of the whole audit, in order: part of its identity
    // (a shard's `order` indexes this list).
    let all_paths: Vec<String> = jobs.iter().map(|j| j.path.display().to_string()).collect();
    let (order, jobs): (Vec<usize>, Vec<Job>) = jobs
        .into_iter()
        .enumerate()
        .filter(|(_, j)| mine_owners.contains(&j.owner))
        .unzip();
    let dataset = a
        .inputs
        .iter()
        .find(|i| i.is_dir() && i.join("manifest.toml").is_file());
    let cell = a.worker.apply(super::load_cell(
        super::dataset_cell(a.cell.as_deref(), dataset.map(PathBuf::as_path)).as_deref(),
    )?)?;
    let mut opts = ReadOptions::from_cell(&cell);
    opts.paths = super::path_policy(a.allow_outside_paths);
    opts.window = a.worker.window()?;
    let model = match &a.model {
        Some(m) => {
            let mf = ModelFile::read(m)?;
            let predictor = mf.predictor(&cell, m)?;
            Some((mf, predictor))
        }
        None => None,
    };
    let working = match &model {
        Some((_, p)) => p.working.clone(),
        None => WorkingPositionModel::from_cell(&cell)?,
    };
    let ctx = Ctx {
        cell,
        opts,
        working,
        model,
    };
    let p = ctx.cell.params();
    let setup = Setup {
        ssm: p.ssm.ssm(),
        body_radius_m: p.task.body_radius_m,
        tool_radius_m: p.ssm.tool_radius_m,
        max_gap_ns: (p.ssm.max_gap_s * 1e9) as i64,
    };
    let arm = crate::arm::Arm::from_cell(&ctx.cell);
    // A shard: its identity, its key, its lock; a rerun with the same key
    // does nothing.
    let mut shard_ctx = None;
    if sharded {
        let cell_path = super::dataset_cell(a.cell.as_deref(), dataset.map(PathBuf::as_path));
        let file_sha = |p: &Path| -> Result<String> {
            Ok(crate::io::manifest::InputRef::of(p)
                .with_context(|| format!("hashing {}", p.display()))?
                .sha256)
        };
        let inputs: Vec<String> = a.inputs.iter().map(|i| i.display().to_string()).collect();
        let mut id_parts = vec!["coworker.audit".to_string()];
        id_parts.extend(inputs.iter().cloned());
        id_parts.push(match &cell_path {
            Some(c) => file_sha(c)?,
            None => "built-in cell".into(),
        });
        id_parts.push(match &a.model {
            Some(m) => file_sha(m)?,
            None => "no model".into(),
        });
        id_parts.push(format!(
            "{:?} {} {}",
            a.worker, a.viz, a.allow_outside_paths
        ));
        id_parts.extend(all_paths.iter().cloned());
        let audit_id = key_of(&id_parts.iter().map(String::as_str).collect::<Vec<_>>());
        let mut key_parts = vec![audit_id.clone(), super::shard::code_id().to_string()];
        for j in &jobs {
            key_parts.push(format!("{} {}", j.path.display(), file_sha(&j.path)?));
        }
        let key = key_of(&key_parts.iter().map(String::as_str).collect::<Vec<_>>());
        let stem = format!("audit-{}", a.shard.stem());
        let doc_path = a.out.join("shards").join(format!("{stem}.json"));
        let lock_path = a.out.join("shards").join(format!("{stem}.lock"));
        let Some(lock) = Lock::try_take(&lock_path)? else {
            bail!(
                "{}: audit shard {} is being written by another process ({}); wait for it to finish",
                a.out.display(),
                a.shard,
                std::fs::read_to_string(&lock_path).unwrap_or_default().trim()
            );
        };
        for (p, d) in audit_shard_docs(&a.out)? {
            let other_lock = p.with_extension("lock");
            // Superseded: another K of this audit, or (--force) another
            // audit; unless its process is writing it now.
            let superseded = (d.audit_id == audit_id && d.count != a.shard.count)
                || (d.audit_id != audit_id && a.force);
            if superseded && p != doc_path && !Lock::held(&other_lock)? {
                std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
                continue;
            }
            if d.audit_id != audit_id {
                bail!(
                    "{} holds another audit's shard ({}, audit {}) than this one ({}); choose another --out, or pass --force",
                    a.out.display(),
                    p.display(),
                    short(&d.audit_id),
                    short(&audit_id)
                );
            }
            if d.index == a.shard.index && d.count == a.shard.count && d.key == key && !a.force {
                a.lines.out(&format!(
                    "audit shard {} is up to date ({} recordings); nothing to do",
                    a.shard,
                    d.summary.recordings.len()
                ));
                return Ok(if d.outcome == "warnings" {
                    Outcome::Warnings
                } else {
                    Outcome::Ok
                });
            }
        }
        shard_ctx = Some((audit_id, key, inputs, doc_path, lock));
    }
    let done = std::sync::atomic::AtomicU64::new(0);
    use rayon::prelude::*;
    let results: Vec<Result<RecordingAudit>> = jobs
        .par_iter()
        .map(|j| {
            let r = audit_one(&ctx, &a.out, j, &arm, &setup, a.viz)
                .with_context(|| format!("auditing {}", j.path.display()));
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            bar.progress(n, jobs.len() as u64, &j.path.display().to_string());
            r
        })
        .collect();
    let recordings = results.into_iter().collect::<Result<Vec<_>>>()?;
    let warned = recordings
        .iter()
        .any(|r| r.findings > 0 || r.missed_deliveries > 0 || !r.notes.is_empty());
    for r in &recordings {
        let min = r
            .min_separation_m
            .map(|m| format!("min separation {m:.3} m"))
            .unwrap_or_else(|| "no audited sample".into());
        let wait = r
            .waiting_max_s
            .map(|w| format!(", waiting <= {w:.2} s"))
            .unwrap_or_default();
        a.lines.out(&format!(
            "{}: {} samples, {min}, {} SSM finding(s), {} deliveries ({} missed){wait}{}",
            r.path,
            r.samples,
            r.findings,
            r.deliveries,
            r.missed_deliveries,
            if r.notes.is_empty() {
                String::new()
            } else {
                format!(", {} note(s)", r.notes.len())
            }
        ));
    }
    let s = AuditSummary {
        format: "coworker.audit-summary".into(),
        schema_version: AUDIT_SCHEMA,
        ssm: p.ssm.clone(),
        body_radius_m: p.task.body_radius_m,
        min_separation_m: p.task.min_separation_m,
        max_waiting_s: p.task.max_waiting_s,
        abnormality_threshold_d2: match &ctx.model {
            Some(_) => Some(crate::sim::SafeStopParams::from_cell(&ctx.cell)?.threshold_d2),
            None => None,
        },
        model: a.model.as_ref().map(|m| m.display().to_string()),
        recordings,
    };
    match shard_ctx {
        None => {
            // An unsharded audit replaces the shards of an earlier one.
            for (p, _) in audit_shard_docs(&a.out)? {
                std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
            }
            super::files::write_json(&summary_path, &s)?
        }
        Some((audit_id, key, inputs, doc_path, _lock)) => {
            super::files::write_json(
                &doc_path,
                &AuditShardDoc {
                    header: super::files::Header::new(AUDIT_SHARD_FORMAT, AUDIT_SHARD_SCHEMA),
                    audit_id,
                    key,
                    inputs,
                    shard: a.shard.to_string(),
                    index: a.shard.index,
                    count: a.shard.count,
                    all_owners: owners.into_iter().map(|o| o.0).collect(),
                    partition: assignment,
                    order,
                    outcome: super::shard::outcome_name(Outcome::from_warned(warned)).into(),
                    summary: s,
                },
            )?;
            a.lines.out(&format!(
                "audit shard {} written to {} (owners: {}); once every shard is done: coworker report {}",
                a.shard,
                a.out.display(),
                if mine_owners.is_empty() {
                    "none".to_string()
                } else {
                    mine_owners.join(", ")
                },
                a.out.display()
            ));
        }
    }
    bar.finish();
    Ok(Outcome::from_warned(warned))
}

/// The audit shard documents under `dir/shards`, by file name.
pub fn audit_shard_docs(dir: &Path) -> Result<Vec<(PathBuf, AuditShardDoc)>> {
    super::shard::docs_in(dir, "audit-shard-", AUDIT_SHARD_FORMAT, AUDIT_SHARD_SCHEMA)
}

/// The audit summary of a directory of audit shards (None: no shards):
/// every shard of one audit, every owner in a shard; the recordings in the
/// whole audit's order, so it equals the unsharded audit's summary.
pub fn merge_shards(dir: &Path) -> Result<Option<AuditSummary>> {
    let docs = audit_shard_docs(dir)?;
    let Some((first_path, first)) = docs.first() else {
        return Ok(None);
    };
    for (p, d) in &docs {
        if d.audit_id != first.audit_id {
            bail!(
                "{}: audit shards of two different audits: {} is audit {}, {} is audit {}; put each audit in its own directory",
                dir.display(),
                first_path.display(),
                short(&first.audit_id),
                p.display(),
                short(&d.audit_id)
            );
        }
    }
    // Every shard document present (of any K: the recordings' order is
    // the audit's, the same for every K) contributes its recordings.
    let mut rows: Vec<(usize, RecordingAudit)> = Vec::new();
    let mut covered: std::collections::BTreeSet<&String> = Default::default();
    for (_, d) in &docs {
        covered.extend(d.partition.get(d.index as usize).into_iter().flatten());
        rows.extend(
            d.order
                .iter()
                .copied()
                .zip(d.summary.recordings.iter().cloned()),
        );
    }
    if let Some(missing) = first.all_owners.iter().find(|o| !covered.contains(o)) {
        let i = first
            .partition
            .iter()
            .position(|s| s.contains(missing))
            .unwrap_or(0);
        bail!(
            "{}: {missing} is not audited: audit shard {i}/{} has not finished; rerun it: coworker audit {} --shard {i}/{} --out {}",
            dir.display(),
            first.count,
            first.inputs.join(" "),
            first.count,
            dir.display()
        );
    }
    rows.sort_by_key(|r| r.0);
    rows.dedup_by_key(|r| r.0);
    let mut s = first.summary.clone();
    s.recordings = rows.into_iter().map(|r| r.1).collect();
    Ok(Some(s))
}

fn audit_one(
    a: &Ctx,
    out: &Path,
    j: &Job,
    arm: &crate::arm::Arm,
    setup: &Setup,
    viz: bool,
) -> Result<RecordingAudit> {
    let p = a.cell.params();
    // Every person the source names; the legacy worker topic is one track.
    let (tracks, mut issues): (Vec<Track>, _) = match &a.opts.worker {
        Some((source, _, _)) => {
            let (people, issues, _) = read_people(&j.path, &a.opts, source)?;
            let t = people
                .tracks
                .iter()
                .map(|t| {
                    (
                        t.id.as_ref()
                            .map(|i| i.to_string())
                            .unwrap_or_else(|| "worker".into()),
                        t.points
                            .iter()
                            .map(|p| (p.t_ns(), [p.xyz[0], p.xyz[1]]))
                            .collect(),
                    )
                })
                .collect();
            (t, issues)
        }
        None => {
            let w = read_worker(&j.path, &a.opts)?;
            let pts = w
                .samples
                .iter()
                .map(|s| (w.origin_ns + (s.t_s * 1e9).round() as i64, [s.x, s.y]))
                .collect();
            (vec![("worker".to_string(), pts)], w.issues)
        }
    };
    // The robot: TF link frames when the cell names them, else the joints.
    let (joints, frames);
    let (robot, robot_messages, median_skew_ns) = if p.robot.link_frames.is_empty() {
        let r = crate::io::robot::read_joints(
            &j.path,
            &a.opts,
            &p.sensor.joint_topic,
            &p.arm.joint_names,
        )?;
        issues.extend(r.issues.iter().cloned());
        joints = r.joints;
        (
            audit::Robot::Arm(arm, &joints),
            r.messages,
            r.median_skew_ns,
        )
    } else {
        let r = crate::io::robot::read_frames(
            &j.path,
            &a.opts,
            &p.robot.link_frames,
            p.sensor.cell_frame.as_deref(),
        )?;
        issues.extend(r.issues.iter().cloned());
        frames = r.frames;
        (audit::Robot::Frames(&frames), r.messages, r.median_skew_ns)
    };
    let refs: Vec<audit::PersonTrack<'_>> = tracks
        .iter()
        .map(|(i, v)| (i.as_str(), v.as_slice()))
        .collect();
    let rows = audit::series(&robot, &refs, setup);
    let found = audit::findings(&rows, setup.max_gap_ns);
    let origin = tracks
        .iter()
        .filter_map(|t| t.1.first().map(|p| p.0))
        .min()
        .unwrap_or(0);
    let mut notes: Vec<String> = issues.iter().map(|i| i.message.clone()).collect();
    notes.extend(robot_gaps(robot.times(), setup.max_gap_ns, origin));
    let skew_s = median_skew_ns as f64 * 1e-9;
    if skew_s.abs() > p.ssm.max_clock_skew_s {
        notes.push(format!(
            "the robot's header stamps differ from the log times by {skew_s:.3} s (median; ssm.max_clock_skew_s {})",
            p.ssm.max_clock_skew_s
        ));
    }
    let total: usize = tracks.iter().map(|t| t.1.len()).sum();
    // Each sample below counts until the person's next sample (none after
    // a gap or the last one).
    let below: f64 = rows
        .iter()
        .zip(rows.iter().skip(1).map(Some).chain(std::iter::once(None)))
        .filter(|(r, _)| r.separation_m < p.task.min_separation_m)
        .filter_map(|(r, next)| {
            let n = next.filter(|n| n.person == r.person && n.t_ns - r.t_ns <= setup.max_gap_ns)?;
            Some((n.t_ns - r.t_ns) as f64 * 1e-9)
        })
        .sum();
    let min = rows
        .iter()
        .min_by(|x, y| x.separation_m.total_cmp(&y.separation_m));
    let rel: Vec<&str> = j.partition.iter().map(String::as_str).collect();
    let series_dir = crate::io::untrusted::out_path(&out.join("series"), &rel)?;
    let findings_dir = crate::io::untrusted::out_path(&out.join("findings"), &rel)?;
    let prov =
        serde_json::json!({"recording": j.path.display().to_string(), "cell": p.name}).to_string();
    write_series(&series_dir.join("part.parquet"), &rows, origin, &prov)?;
    write_findings(&findings_dir, &found, origin, &prov)?;
    let served = deliveries_of(a, &robot, &tracks, &rows, setup.max_gap_ns);
    let names: Vec<&str> = a.cell.positions().iter().map(|w| w.name.as_str()).collect();
    write_deliveries(
        &crate::io::untrusted::out_path(&out.join("deliveries"), &rel)?,
        &served,
        &names,
        origin,
        &prov,
    )?;
    let (stops, max_d2) = match &a.model {
        Some((mf, predictor)) => {
            let (scores, stops) = abnormality_of(a, mf, predictor, &tracks, origin)?;
            let max = scores
                .iter()
                .flat_map(|s| s.1.iter().map(|v| v.1))
                .max_by(f64::total_cmp);
            write_scores(
                &crate::io::untrusted::out_path(&out.join("abnormality"), &rel)?
                    .join("part.parquet"),
                &scores,
                &prov,
            )?;
            (stops, max)
        }
        None => (Vec::new(), None),
    };
    if viz {
        let dir = crate::io::untrusted::out_path(&out.join("viz"), &rel)?;
        let (scenes, events) = replay(a, &robot, &rows, &found, &served, &stops, origin, setup);
        crate::io::viz_mcap::write_scenes(&dir.join("audit.viz.mcap"), scenes, &events)?;
    }
    let waits: Vec<f64> = served.iter().filter_map(|d| d.waiting_s).collect();
    Ok(RecordingAudit {
        path: j.path.display().to_string(),
        partition: j.partition.join("/"),
        samples: rows.len(),
        samples_without_robot: total - rows.len(),
        persons: tracks.len(),
        min_separation_m: min.map(|r| r.separation_m),
        min_separation_person: min.map(|r| r.person.clone()),
        min_separation_t_s: min.map(|r| (r.t_ns - origin) as f64 * 1e-9),
        time_below_min_separation_s: below,
        findings: found.len(),
        worst_margin_m: found
            .iter()
            .map(|f| f.worst_margin_m)
            .min_by(f64::total_cmp),
        deliveries: served.len(),
        missed_deliveries: served.iter().filter(|d| d.missed).count(),
        waiting_mean_s: (!waits.is_empty()).then(|| waits.iter().sum::<f64>() / waits.len() as f64),
        waiting_max_s: waits.iter().copied().max_by(f64::total_cmp),
        safe_stops: stops,
        max_abnormality_d2: max_d2,
        robot_messages,
        robot_clock_skew_s: skew_s,
        notes,
    })
}

/// Every person's deliveries from the log: their visits (eq. 3), served by
/// the robot's stays at the targets.
fn deliveries_of(
    a: &Ctx,
    robot: &audit::Robot<'_>,
    tracks: &[Track],
    rows: &[Row],
    max_gap_ns: i64,
) -> Vec<Delivery> {
    let t = &a.cell.params().task;
    // Eq. 43: the target is the working position's mean (the model's,
    // else the cell's) plus the cell's offset, as the robot aimed.
    let targets: Vec<(usize, nalgebra::Vector2<f64>)> = (0..a.cell.positions().len())
        .filter_map(|i| delivery_target(&a.working, &a.cell, i).map(|g| (i, g)))
        .collect();
    let rule = Arrival {
        tolerance_m: t.target_tolerance_m,
        rest_speed_m_s: t.rest_speed_m_s,
    };
    let stays = deliveries::stays(robot, &targets, rule, max_gap_ns);
    let has_target = |i: usize| a.cell.delivery_target(i).is_some();
    let mut out = Vec::new();
    for (id, pts) in tracks {
        let v = deliveries::visits(pts, &a.working, max_gap_ns, (t.dwell_s * 1e9) as i64);
        let mine: Vec<&Row> = rows.iter().filter(|r| &r.person == id).collect();
        out.extend(deliveries::deliveries(id, &v, &stays, &has_target, &mine));
    }
    out.sort_by_key(|d| d.worker_arrived_ns);
    out
}

/// The Foxglove replay of one audited recording: a scene at every person
/// sample time (the robot's links, each person sampled then with the S_p
/// circle), and the findings, deliveries and would-be safe stops as events.
#[allow(clippy::too_many_arguments)]
fn replay(
    a: &Ctx,
    robot: &audit::Robot<'_>,
    rows: &[Row],
    found: &[Finding],
    served: &[Delivery],
    stops: &[SafeStopRecord],
    origin: i64,
    setup: &Setup,
) -> (
    Vec<(f64, crate::sim::viz::SceneUpdate)>,
    Vec<crate::sim::viz::VizEvent>,
) {
    use crate::sim::viz::{audit_scene, AuditPerson, VizEvent};
    let s = |ns: i64| (ns - origin) as f64 * 1e-9;
    let mut by_t: std::collections::BTreeMap<i64, Vec<&Row>> = Default::default();
    for r in rows {
        by_t.entry(r.t_ns).or_default().push(r);
    }
    let mut scenes = Vec::with_capacity(by_t.len());
    for (t, rs) in by_t {
        let Some(l) = robot.at(t, setup.max_gap_ns) else {
            continue;
        };
        let persons: Vec<AuditPerson> = rs
            .iter()
            .map(|r| AuditPerson {
                id: r.person.clone(),
                xy: nalgebra::Vector2::new(r.xy[0], r.xy[1]),
                guard_m: r.s_p_m + setup.body_radius_m,
                violation: r.margin_m() < 0.0,
            })
            .collect();
        scenes.push((
            s(t),
            audit_scene(
                s(t),
                &l.points,
                setup.tool_radius_m,
                setup.body_radius_m,
                &persons,
            ),
        ));
    }
    let names: Vec<&str> = a.cell.positions().iter().map(|w| w.name.as_str()).collect();
    let mut events: Vec<VizEvent> = Vec::new();
    for f in found {
        events.push(VizEvent {
            t_s: s(f.start_ns),
            level: 3,
            message: format!(
                "SSM finding ({}): separation below S_p until {:.2} s, worst margin {:.3} m (separation {:.3} m, S_p {:.3} m, robot {:.2} m/s)",
                f.person, s(f.end_ns), f.worst_margin_m, f.separation_m, f.s_p_m, f.robot_speed_m_s
            ),
        });
    }
    for d in served {
        let (t, level, message) = match (d.waiting_s, d.robot_reached_ns) {
            (Some(w), Some(r)) => (
                s(r),
                2,
                format!(
                    "delivery to {} ({}): waiting {w:.2} s",
                    names[d.to], d.person
                ),
            ),
            _ => (
                s(d.worker_left_ns),
                3,
                format!(
                    "delivery to {} missed: {} left before the robot arrived",
                    names[d.to], d.person
                ),
            ),
        };
        events.push(VizEvent {
            t_s: t,
            level,
            message,
        });
    }
    for st in stops {
        events.push(VizEvent {
            t_s: st.start_s,
            level: 3,
            message: format!(
                "the safe-stop rule would stop the robot ({}: D_M^2 up to {:.1})",
                st.person, st.max_d2
            ),
        });
    }
    events.sort_by(|x, y| x.t_s.total_cmp(&y.t_s));
    (scenes, events)
}

/// A person's abnormality scores: (person, [(s from the origin, D_M^2)]).
type Scores = (String, Vec<(f64, f64)>);

/// Every person's one-step abnormality score under the model (on the
/// cell's sensor grid, as learned) and the safe stops the rule would have
/// made.
fn abnormality_of(
    a: &Ctx,
    mf: &ModelFile,
    predictor: &Predictor,
    tracks: &[Track],
    origin: i64,
) -> Result<(Vec<Scores>, Vec<SafeStopRecord>)> {
    let p = a.cell.params();
    let ss = crate::sim::SafeStopParams::from_cell(&a.cell)?;
    let mut scores = Vec::new();
    let mut stops = Vec::new();
    for (id, pts) in tracks {
        let raw: Vec<crate::track::Sample> = pts
            .iter()
            .map(|&(t, xy)| crate::track::Sample {
                t_s: (t - origin) as f64 * 1e-9,
                x: xy[0],
                y: xy[1],
            })
            .collect();
        let (grid, _) = crate::track::prepare(&raw, p.sensor.dt_s, p.sensor.max_gap_periods);
        let mut f = super::forecaster(
            predictor,
            mf.calibration.as_ref(),
            super::Mode::Adaptive,
            &a.cell,
        )?;
        let s = abnormal::scores(f.as_mut(), &grid);
        let max_step = 1.5 * p.sensor.dt_s;
        for st in abnormal::safe_stops(&s, ss.threshold_d2, ss.after_s, ss.resume_s, max_step) {
            stops.push(SafeStopRecord {
                person: id.clone(),
                start_s: st.start_s,
                end_s: st.end_s,
                max_d2: st.max_d2,
            });
        }
        scores.push((id.clone(), s));
    }
    Ok((scores, stops))
}

fn write_scores(path: &Path, scores: &[Scores], prov: &str) -> Result<()> {
    let th = |v: &Scores| v.1.len();
    let n: usize = scores.iter().map(th).sum();
    let (mut person, mut t, mut d2) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    for (id, s) in scores {
        for &(ts, d) in s {
            person.push(id.clone());
            t.push(ts);
            d2.push(d);
        }
    }
    let cols = vec![
        Column::new("t_s".into(), t),
        Column::new("person".into(), person),
        Column::new("d2".into(), d2),
    ];
    write_parquet(path, cols, AUDIT_FORMAT, AUDIT_SCHEMA, prov)?;
    Ok(())
}

const DELIVERY_HEADER: [&str; 11] = [
    "person",
    "from",
    "to",
    "robot_moved_s",
    "worker_arrived_s",
    "robot_reached_s",
    "worker_left_s",
    "waiting_s",
    "missed",
    "min_separation_m",
    "min_end_distance_m",
];

fn write_deliveries(
    dir: &Path,
    d: &[Delivery],
    names: &[&str],
    origin: i64,
    prov: &str,
) -> Result<()> {
    let s = |ns: i64| (ns - origin) as f64 * 1e-9;
    let name = |i: Option<usize>| i.map(|i| names[i].to_string()).unwrap_or_default();
    let opt = |v: Option<f64>, p: usize| v.map(|x| format!("{x:.p$}")).unwrap_or_default();
    let rows: Vec<Vec<String>> = d
        .iter()
        .map(|x| {
            vec![
                x.person.clone(),
                name(x.from),
                name(Some(x.to)),
                opt(x.robot_moved_ns.map(s), 3),
                format!("{:.3}", s(x.worker_arrived_ns)),
                opt(x.robot_reached_ns.map(s), 3),
                format!("{:.3}", s(x.worker_left_ns)),
                opt(x.waiting_s, 3),
                x.missed.to_string(),
                opt(x.min_separation_m, 4),
                opt(x.min_end_distance_m, 4),
            ]
        })
        .collect();
    crate::io::table::write_csv(&dir.join("deliveries.csv"), &DELIVERY_HEADER, &rows)?;
    let f = |g: fn(&Delivery) -> Option<f64>| d.iter().map(g).collect::<Vec<Option<f64>>>();
    let cols = vec![
        Column::new(
            "person".into(),
            d.iter().map(|x| x.person.clone()).collect::<Vec<_>>(),
        ),
        Column::new(
            "from".into(),
            d.iter()
                .map(|x| x.from.map(|i| names[i].to_string()))
                .collect::<Vec<Option<String>>>(),
        ),
        Column::new(
            "to".into(),
            d.iter()
                .map(|x| names[x.to].to_string())
                .collect::<Vec<_>>(),
        ),
        Column::new(
            "robot_moved_s".into(),
            d.iter()
                .map(|x| x.robot_moved_ns.map(s))
                .collect::<Vec<Option<f64>>>(),
        ),
        Column::new(
            "worker_arrived_s".into(),
            d.iter()
                .map(|x| s(x.worker_arrived_ns))
                .collect::<Vec<f64>>(),
        ),
        Column::new(
            "robot_reached_s".into(),
            d.iter()
                .map(|x| x.robot_reached_ns.map(s))
                .collect::<Vec<Option<f64>>>(),
        ),
        Column::new(
            "worker_left_s".into(),
            d.iter().map(|x| s(x.worker_left_ns)).collect::<Vec<f64>>(),
        ),
        Column::new("waiting_s".into(), f(|x| x.waiting_s)),
        Column::new(
            "missed".into(),
            d.iter().map(|x| x.missed).collect::<Vec<bool>>(),
        ),
        Column::new("min_separation_m".into(), f(|x| x.min_separation_m)),
        Column::new("min_end_distance_m".into(), f(|x| x.min_end_distance_m)),
    ];
    write_parquet(
        &dir.join("part.parquet"),
        cols,
        AUDIT_FORMAT,
        AUDIT_SCHEMA,
        prov,
    )?;
    Ok(())
}

/// The robot topic's gaps longer than `max_gap_ns`: "stops at t for d s".
fn robot_gaps(t_ns: &[i64], max_gap_ns: i64, origin: i64) -> Vec<String> {
    t_ns.windows(2)
        .filter(|w| w[1] - w[0] > max_gap_ns)
        .map(|w| {
            format!(
                "the robot topic stops at {:.3} s for {:.3} s (no separation there)",
                (w[0] - origin) as f64 * 1e-9,
                (w[1] - w[0]) as f64 * 1e-9
            )
        })
        .collect()
}

fn write_series(path: &Path, rows: &[Row], origin: i64, prov: &str) -> Result<()> {
    let f = |g: fn(&Row) -> f64| rows.iter().map(g).collect::<Vec<f64>>();
    let cols = vec![
        Column::new(
            "t_s".into(),
            rows.iter()
                .map(|r| (r.t_ns - origin) as f64 * 1e-9)
                .collect::<Vec<f64>>(),
        ),
        Column::new(
            "stamp_ns".into(),
            rows.iter().map(|r| r.t_ns).collect::<Vec<i64>>(),
        ),
        Column::new(
            "person".into(),
            rows.iter()
                .map(|r| r.person.clone())
                .collect::<Vec<String>>(),
        ),
        Column::new("x_m".into(), f(|r| r.xy[0])),
        Column::new("y_m".into(), f(|r| r.xy[1])),
        Column::new("separation_m".into(), f(|r| r.separation_m)),
        Column::new(
            "link".into(),
            rows.iter().map(|r| r.link as i32).collect::<Vec<i32>>(),
        ),
        Column::new("v_h_m_s".into(), f(|r| r.v_h_m_s)),
        Column::new("v_r_m_s".into(), f(|r| r.v_r_m_s)),
        Column::new("robot_speed_m_s".into(), f(|r| r.robot_speed_m_s)),
        Column::new("s_p_m".into(), f(|r| r.s_p_m)),
        Column::new("margin_m".into(), f(Row::margin_m)),
        Column::new("end_distance_m".into(), f(|r| r.end_distance_m)),
        Column::new(
            "violation".into(),
            rows.iter()
                .map(|r| r.margin_m() < 0.0)
                .collect::<Vec<bool>>(),
        ),
    ];
    write_parquet(path, cols, AUDIT_FORMAT, AUDIT_SCHEMA, prov)?;
    Ok(())
}

const FINDING_HEADER: [&str; 7] = [
    "person",
    "start_s",
    "end_s",
    "worst_margin_m",
    "separation_m",
    "s_p_m",
    "robot_speed_m_s",
];

fn write_findings(dir: &Path, found: &[Finding], origin: i64, prov: &str) -> Result<()> {
    let s = |ns: i64| (ns - origin) as f64 * 1e-9;
    let rows: Vec<Vec<String>> = found
        .iter()
        .map(|f| {
            vec![
                f.person.clone(),
                format!("{:.3}", s(f.start_ns)),
                format!("{:.3}", s(f.end_ns)),
                format!("{:.4}", f.worst_margin_m),
                format!("{:.4}", f.separation_m),
                format!("{:.4}", f.s_p_m),
                format!("{:.4}", f.robot_speed_m_s),
            ]
        })
        .collect();
    crate::io::table::write_csv(&dir.join("findings.csv"), &FINDING_HEADER, &rows)?;
    let f64s = |g: fn(&Finding) -> f64| found.iter().map(g).collect::<Vec<f64>>();
    let cols = vec![
        Column::new(
            "person".into(),
            found
                .iter()
                .map(|f| f.person.clone())
                .collect::<Vec<String>>(),
        ),
        Column::new(
            "start_s".into(),
            found.iter().map(|f| s(f.start_ns)).collect::<Vec<f64>>(),
        ),
        Column::new(
            "end_s".into(),
            found.iter().map(|f| s(f.end_ns)).collect::<Vec<f64>>(),
        ),
        Column::new("worst_margin_m".into(), f64s(|f| f.worst_margin_m)),
        Column::new("separation_m".into(), f64s(|f| f.separation_m)),
        Column::new("s_p_m".into(), f64s(|f| f.s_p_m)),
        Column::new("robot_speed_m_s".into(), f64s(|f| f.robot_speed_m_s)),
    ];
    write_parquet(
        &dir.join("part.parquet"),
        cols,
        AUDIT_FORMAT,
        AUDIT_SCHEMA,
        prov,
    )?;
    Ok(())
}
