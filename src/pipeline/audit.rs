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

use super::{Lines, Outcome, Progress};
use crate::audit::{self, Finding, Joints, Row, Setup};
use crate::cell::Cell;
use crate::io::recording::{read_people, read_worker, ReadOptions};
use crate::io::table::write_parquet;
use anyhow::{bail, Context, Result};
use polars::prelude::Column;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Format of the audit's Parquet tables and summary.
pub const AUDIT_FORMAT: &str = "coworker.audit";
/// Their schema version.
pub const AUDIT_SCHEMA: u32 = 1;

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
    /// Read bag data files that lie outside the bag directory.
    pub allow_outside_paths: bool,
    /// Where the summary lines go.
    pub lines: Lines,
}

/// The cell and the reading options of an audit.
struct Ctx {
    cell: Cell,
    opts: ReadOptions,
}

/// A person's id and samples (stamp ns, x, y).
type Track = (String, Vec<(i64, [f64; 2])>);

/// One recording to audit and its partition.
#[derive(Debug, Clone)]
struct Job {
    path: PathBuf,
    partition: Vec<String>,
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
    /// JointState messages read.
    pub robot_messages: usize,
    /// Median stamp - log time of the robot's messages, s.
    pub robot_clock_skew_s: f64,
    /// Everything the reader and the audit noticed (gaps, skew, truncation).
    pub notes: Vec<String>,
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
            out.push(Job {
                path: i.clone(),
                partition: vec![format!("recording={}", crate::report::html::slug(stem))],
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
    if summary_path.exists() && !a.force {
        bail!(
            "{} already exists; pass --force to replace the audit there",
            summary_path.display()
        );
    }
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
    let ctx = Ctx { cell, opts };
    let p = ctx.cell.params();
    let setup = Setup {
        ssm: p.ssm.ssm(),
        body_radius_m: p.task.body_radius_m,
        tool_radius_m: p.ssm.tool_radius_m,
        max_gap_ns: (p.ssm.max_gap_s * 1e9) as i64,
    };
    let arm = crate::arm::Arm::from_cell(&ctx.cell);
    let done = std::sync::atomic::AtomicU64::new(0);
    use rayon::prelude::*;
    let results: Vec<Result<RecordingAudit>> = jobs
        .par_iter()
        .map(|j| {
            let r = audit_one(&ctx, &a.out, j, &arm, &setup)
                .with_context(|| format!("auditing {}", j.path.display()));
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            bar.progress(n, jobs.len() as u64, &j.path.display().to_string());
            r
        })
        .collect();
    let recordings = results.into_iter().collect::<Result<Vec<_>>>()?;
    let warned = recordings
        .iter()
        .any(|r| r.findings > 0 || !r.notes.is_empty());
    for r in &recordings {
        let min = r
            .min_separation_m
            .map(|m| format!("min separation {m:.3} m"))
            .unwrap_or_else(|| "no audited sample".into());
        a.lines.out(&format!(
            "{}: {} samples, {min}, {} SSM finding(s){}",
            r.path,
            r.samples,
            r.findings,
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
        recordings,
    };
    super::files::write_json(&summary_path, &s)?;
    bar.finish();
    Ok(Outcome::from_warned(warned))
}

fn audit_one(
    a: &Ctx,
    out: &Path,
    j: &Job,
    arm: &crate::arm::Arm,
    setup: &Setup,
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
    let robot =
        crate::io::robot::read_joints(&j.path, &a.opts, &p.sensor.joint_topic, &p.arm.joint_names)?;
    issues.extend(robot.issues.iter().cloned());
    let refs: Vec<audit::PersonTrack<'_>> = tracks
        .iter()
        .map(|(i, v)| (i.as_str(), v.as_slice()))
        .collect();
    let rows = audit::series(arm, &robot.joints, &refs, setup);
    let found = audit::findings(&rows, setup.max_gap_ns);
    let origin = tracks
        .iter()
        .filter_map(|t| t.1.first().map(|p| p.0))
        .min()
        .unwrap_or(0);
    let mut notes: Vec<String> = issues.iter().map(|i| i.message.clone()).collect();
    notes.extend(robot_gaps(&robot.joints, setup.max_gap_ns, origin));
    let skew_s = robot.median_skew_ns as f64 * 1e-9;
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
        robot_messages: robot.messages,
        robot_clock_skew_s: skew_s,
        notes,
    })
}

/// The robot topic's gaps longer than `max_gap_ns`: "stops at t for d s".
fn robot_gaps(j: &Joints, max_gap_ns: i64, origin: i64) -> Vec<String> {
    j.t_ns
        .windows(2)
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
