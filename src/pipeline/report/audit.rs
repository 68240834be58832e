//! `report` of an audit directory (`audit-summary.json` and its hive
//! partitions): the verdict on the recorded robot, every ISO/TS 15066 SSM
//! finding with a plot of separation against S_p around it, the recordings
//! one by one, and waiting and separation per participant across trials.

use super::data::f64_column;
use super::{ReportSummary, Table};
use crate::io::table::read_parquet;
use crate::pipeline::audit::{AuditSummary, RecordingAudit, AUDIT_FORMAT, AUDIT_SCHEMA};
use crate::pipeline::{Lines, Outcome};
use crate::report::chart::{Chart, Reference, Series, Style};
use crate::report::fmt_opt;
use crate::report::page::{Block, Page, Plot, Section};
use anyhow::{Context, Result};
use std::path::Path;

/// Findings drawn as plots (the worst first); the table lists them all.
const PLOTTED: usize = 12;
/// Seconds shown before and after a finding.
const PAD_S: f64 = 2.0;

/// One finding as the report lists it.
struct Row {
    partition: String,
    person: String,
    start_s: f64,
    end_s: f64,
    worst_margin_m: f64,
    separation_m: f64,
    s_p_m: f64,
    robot_speed_m_s: f64,
}

/// `(participant, trial)` of a `participant=A/trial=03` partition.
fn keys(partition: &str) -> Option<(String, u32)> {
    let mut p = None;
    let mut t = None;
    for part in partition.split('/') {
        if let Some(v) = part.strip_prefix("participant=") {
            p = Some(v.to_string());
        } else if let Some(v) = part.strip_prefix("trial=") {
            t = v.parse().ok();
        }
    }
    Some((p?, t?))
}

fn findings_of(dir: &Path, r: &RecordingAudit) -> Result<Vec<Row>> {
    let path = dir.join("findings").join(&r.partition).join("part.parquet");
    let df = read_parquet(&path, AUDIT_FORMAT, AUDIT_SCHEMA)?;
    let col = |n: &str| f64_column(&df, n, &path);
    let person = df
        .column("person")
        .with_context(|| format!("{}: no column person", path.display()))?
        .str()?
        .clone();
    let (s, e, m, sep, sp, v) = (
        col("start_s")?,
        col("end_s")?,
        col("worst_margin_m")?,
        col("separation_m")?,
        col("s_p_m")?,
        col("robot_speed_m_s")?,
    );
    Ok((0..s.len())
        .map(|i| Row {
            partition: r.partition.clone(),
            person: person.get(i).unwrap_or("").to_string(),
            start_s: s[i],
            end_s: e[i],
            worst_margin_m: m[i],
            separation_m: sep[i],
            s_p_m: sp[i],
            robot_speed_m_s: v[i],
        })
        .collect())
}

/// (t, value) points of a plotted series.
type Points = Vec<(f64, f64)>;

/// (t, separation) and (t, S_p) of one person around a finding.
fn window(dir: &Path, f: &Row) -> Result<(Points, Points)> {
    let path = dir.join("series").join(&f.partition).join("part.parquet");
    let df = read_parquet(&path, AUDIT_FORMAT, AUDIT_SCHEMA)?;
    let col = |n: &str| f64_column(&df, n, &path);
    let (t, sep, sp) = (col("t_s")?, col("separation_m")?, col("s_p_m")?);
    let person = df
        .column("person")
        .with_context(|| format!("{}: no column person", path.display()))?
        .str()?
        .clone();
    let (a, b) = (f.start_s - PAD_S, f.end_s + PAD_S);
    let (mut s1, mut s2) = (Vec::new(), Vec::new());
    for i in 0..t.len() {
        if person.get(i) == Some(f.person.as_str()) && t[i] >= a && t[i] <= b {
            s1.push((t[i], sep[i]));
            s2.push((t[i], sp[i]));
        }
    }
    Ok((s1, s2))
}

/// Renders the audit in `dir` to `out` (index.html, report.md, tables/, plots/).
pub fn render(dir: &Path, out: &Path, lines: &Lines) -> Result<ReportSummary> {
    let path = dir.join("audit-summary.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let s: AuditSummary =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    if s.format != "coworker.audit-summary" || s.schema_version > AUDIT_SCHEMA {
        anyhow::bail!(
            "{}: format {:?} schema {} is not an audit summary this coworker reads (schema <= {AUDIT_SCHEMA})",
            path.display(),
            s.format,
            s.schema_version
        );
    }
    let mut findings = Vec::new();
    for r in &s.recordings {
        if r.findings > 0 {
            findings.extend(findings_of(dir, r)?);
        }
    }
    let deliveries: usize = s.recordings.iter().map(|r| r.deliveries).sum();
    let missed: usize = s.recordings.iter().map(|r| r.missed_deliveries).sum();
    let max_wait = s
        .recordings
        .iter()
        .filter_map(|r| r.waiting_max_s)
        .max_by(f64::total_cmp);
    let min_sep = s
        .recordings
        .iter()
        .filter_map(|r| r.min_separation_m)
        .min_by(f64::total_cmp);
    let notes: usize = s.recordings.iter().map(|r| r.notes.len()).sum();
    let ssm_pass = findings.is_empty();
    let wait_pass = missed == 0 && max_wait.is_none_or(|w| w <= s.max_waiting_s);
    let verdict = if ssm_pass && wait_pass {
        "PASS"
    } else {
        "FAIL"
    };
    let mut req = Table::new(&["requirement", "value", "result"]);
    req.push(vec![
        "separation >= S_p (ISO/TS 15066 speed and separation monitoring) at every audited sample"
            .into(),
        format!("{} finding(s)", findings.len()),
        if ssm_pass { "PASS" } else { "FAIL" }.into(),
    ]);
    req.push(vec![
        format!(
            "waiting <= {} s per delivery, no delivery missed",
            s.max_waiting_s
        ),
        format!(
            "max {} s, {missed} of {deliveries} missed",
            fmt_opt(max_wait, 3)
        ),
        if wait_pass { "PASS" } else { "FAIL" }.into(),
    ]);
    let mut page = Page {
        title: format!("audit of {}", dir.display()),
        verdict: verdict.into(),
        summary: format!(
            "{} recording(s): {} SSM finding(s); smallest separation {} m (radii {} m body, {} m tool); {deliveries} deliveries, {missed} missed, longest wait {} s; {notes} note(s) on the data.",
            s.recordings.len(),
            findings.len(),
            fmt_opt(min_sep, 3),
            s.body_radius_m,
            s.ssm.tool_radius_m,
            fmt_opt(max_wait, 2),
        ),
        written_by: crate::WRITTEN_BY.into(),
        definitions: definitions(&s),
        provenance: serde_json::to_string_pretty(&serde_json::json!({
            "audit": dir.display().to_string(),
            "ssm": &s.ssm,
            "model": &s.model,
        }))?,
        sections: Vec::new(),
    };
    let mut verdict_sec = Section::new("requirements", "Requirements");
    verdict_sec.push(Block::table(
        "requirements",
        "Requirements",
        req.clone(),
        "Judged on what the recording holds: the recorded robot's joints through the cell's arm model against every tracked person.",
    ));
    page.sections.push(verdict_sec);
    page.sections
        .push(findings_section(dir, &s, &mut findings)?);
    page.sections.push(recordings_section(&s));
    if let Some(sec) = trials_section(&s) {
        page.sections.push(sec);
    }
    if let Some(sec) = abnormality_section(dir, &s)? {
        page.sections.push(sec);
    }
    let r = page.render()?;
    for t in &r.tables {
        super::write_table(&out.join("tables"), t)?;
    }
    for p in &r.plots {
        let pd = out.join("plots");
        crate::io::atomic::write_file(&pd.join(format!("{}.svg", p.name)), p.svg.as_bytes())?;
        crate::io::atomic::write_file(&pd.join(format!("{}.png", p.name)), &p.png)?;
    }
    let index = out.join("index.html");
    crate::io::atomic::write_file(&index, r.html.as_bytes())?;
    crate::io::atomic::write_file(&out.join("report.md"), r.markdown.as_bytes())?;
    lines.out(&format!("report written to {}", index.display()));
    let mut headline = Table::new(&["figure", "value"]);
    headline.push(vec!["SSM findings".into(), findings.len().to_string()]);
    headline.push(vec!["smallest separation (m)".into(), fmt_opt(min_sep, 3)]);
    headline.push(vec!["deliveries".into(), deliveries.to_string()]);
    headline.push(vec!["missed deliveries".into(), missed.to_string()]);
    headline.push(vec!["longest wait (s)".into(), fmt_opt(max_wait, 3)]);
    Ok(ReportSummary {
        verdict,
        requirements: req,
        headline,
        index,
        outcome: Outcome::Ok,
    })
}

fn definitions(s: &AuditSummary) -> Vec<(String, String)> {
    let m = &s.ssm;
    [
        ("Separation", format!("distance from the person's tracked point to the nearest point of the robot's two link segments, minus the body radius ({} m) and the tool radius ({} m).", s.body_radius_m, m.tool_radius_m)),
        ("S_p", format!("ISO/TS 15066 protective separation distance v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r, with v_h {}, T_r = {} s, stopping at {} m/s^2, C = {} m, Z_d = {} m, Z_r = {} m.",
            match m.human_speed { crate::audit::HumanSpeed::Iso => "the standard's 1.6 m/s".to_string(), crate::audit::HumanSpeed::Measured => "the person's measured speed toward the robot".to_string() },
            m.reaction_time_s, m.stop_deceleration_m_s2, m.intrusion_m, m.human_uncertainty_m, m.robot_uncertainty_m)),
        ("SSM finding", "a run of samples of one person where the separation is below S_p.".into()),
        ("Waiting time", "from the person's arrival at a working position (eq. 3 on the recorded track) to the recorded robot's arrival at rest at that position's delivery target; 0 when the robot was there first.".into()),
        ("Missed delivery", "the person left the working position before the robot arrived there.".into()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

fn findings_section(dir: &Path, s: &AuditSummary, f: &mut [Row]) -> Result<Section> {
    let mut sec = Section::new("ssm-findings", "SSM findings");
    f.sort_by(|a, b| a.worst_margin_m.total_cmp(&b.worst_margin_m));
    if f.is_empty() {
        sec.push(Block::Text(format!(
            "No sample of any person came closer than S_p in the {} recording(s).",
            s.recordings.len()
        )));
        return Ok(sec);
    }
    let mut t = Table::new(&[
        "recording",
        "person",
        "start (s)",
        "end (s)",
        "worst margin (m)",
        "separation (m)",
        "S_p (m)",
        "robot speed (m/s)",
    ]);
    for r in f.iter() {
        t.push(vec![
            r.partition.clone(),
            r.person.clone(),
            format!("{:.2}", r.start_s),
            format!("{:.2}", r.end_s),
            format!("{:.3}", r.worst_margin_m),
            format!("{:.3}", r.separation_m),
            format!("{:.3}", r.s_p_m),
            format!("{:.3}", r.robot_speed_m_s),
        ]);
    }
    sec.push(Block::table(
        "ssm_findings",
        "Every interval with separation below S_p, worst margin first",
        t,
        "Margin = separation - S_p at the worst sample of the interval; the robot's speed is its nearest point's.",
    ));
    let plots: Vec<Plot> = f
        .iter()
        .take(PLOTTED)
        .enumerate()
        .map(|(k, r)| -> Result<Plot> {
            let (sep, sp) = window(dir, r)?;
            Ok(Plot {
                name: format!("ssm_finding_{}", k + 1),
                chart: Chart {
                    title: format!("{} {}", r.partition, r.person),
                    x_label: "time (s)".into(),
                    y_label: "m".into(),
                    series: vec![
                        Series { name: "separation".into(), points: sep, style: Style::Line },
                        Series { name: "S_p".into(), points: sp, style: Style::Line },
                    ],
                    references: vec![Reference::Horizontal(0.0, "contact".into())],
                    y_from_zero: true,
                    x_integer: false,
                },
                caption: format!(
                    "{} ({}): separation below S_p from {:.2} to {:.2} s; worst margin {:.3} m (separation {:.3} m, S_p {:.3} m, robot {:.2} m/s).",
                    r.partition, r.person, r.start_s, r.end_s, r.worst_margin_m, r.separation_m, r.s_p_m, r.robot_speed_m_s
                ),
            })
        })
        .collect::<Result<_>>()?;
    for pair in plots.chunks(2) {
        sec.push(Block::Plots(pair.to_vec()));
    }
    if f.len() > PLOTTED {
        sec.push(Block::Text(format!(
            "The {PLOTTED} worst of {} findings are drawn; the table lists all.",
            f.len()
        )));
    }
    Ok(sec)
}

fn recordings_section(s: &AuditSummary) -> Section {
    let mut sec = Section::new("recordings", "Recordings");
    let mut t = Table::new(&[
        "recording",
        "samples",
        "without robot",
        "persons",
        "min separation (m)",
        "at (s)",
        "below min separation (s)",
        "SSM findings",
        "deliveries",
        "missed",
        "max wait (s)",
        "would-be safe stops",
        "notes",
    ]);
    for r in &s.recordings {
        t.push(vec![
            r.partition.clone(),
            r.samples.to_string(),
            r.samples_without_robot.to_string(),
            r.persons.to_string(),
            fmt_opt(r.min_separation_m, 3),
            fmt_opt(r.min_separation_t_s, 2),
            format!("{:.2}", r.time_below_min_separation_s),
            r.findings.to_string(),
            r.deliveries.to_string(),
            r.missed_deliveries.to_string(),
            fmt_opt(r.waiting_max_s, 2),
            if s.model.is_some() {
                r.safe_stops.len().to_string()
            } else {
                String::new()
            },
            r.notes.join("; "),
        ]);
    }
    sec.push(Block::table(
        "recordings",
        "Per recording",
        t,
        &format!("Time below the minimum separation counts each sample under {} m until the person's next sample. Would-be safe stops (with a model): the paper's abnormality rule on the recorded worker.", s.min_separation_m),
    ));
    sec
}

/// Waiting and separation per participant across trials (a dataset's partitions).
fn trials_section(s: &AuditSummary) -> Option<Section> {
    let mut by: std::collections::BTreeMap<String, Vec<(u32, &RecordingAudit)>> =
        Default::default();
    for r in &s.recordings {
        if let Some((p, t)) = keys(&r.partition) {
            by.entry(p).or_default().push((t, r));
        }
    }
    if by.is_empty() {
        return None;
    }
    let mut sep = Chart {
        title: "Smallest separation per trial".into(),
        x_label: "trial".into(),
        y_label: "separation (m)".into(),
        references: vec![Reference::Horizontal(
            s.min_separation_m,
            format!("{} m", s.min_separation_m),
        )],
        y_from_zero: true,
        x_integer: true,
        ..Chart::default()
    };
    let mut wait = Chart {
        title: "Longest wait per trial".into(),
        x_label: "trial".into(),
        y_label: "waiting time (s)".into(),
        references: vec![Reference::Horizontal(
            s.max_waiting_s,
            format!("max {} s", s.max_waiting_s),
        )],
        y_from_zero: true,
        x_integer: true,
        ..Chart::default()
    };
    let mut by_score: Vec<(String, Points)> = Vec::new();
    for (p, mut v) in by {
        v.sort_by_key(|x| x.0);
        by_score.push((
            p.clone(),
            v.iter()
                .filter_map(|(t, r)| r.max_abnormality_d2.map(|y| (*t as f64, y)))
                .collect(),
        ));
        let pts = |g: fn(&RecordingAudit) -> Option<f64>| {
            v.iter()
                .filter_map(|(t, r)| g(r).map(|y| (*t as f64, y)))
                .collect::<Vec<_>>()
        };
        sep.series.push(Series {
            name: p.clone(),
            points: pts(|r| r.min_separation_m),
            style: Style::LinePoints,
        });
        wait.series.push(Series {
            name: p,
            points: pts(|r| r.waiting_max_s),
            style: Style::LinePoints,
        });
    }
    let mut score = Chart {
        title: "Largest abnormality score per trial".into(),
        x_label: "trial".into(),
        y_label: "D_M^2 (one step ahead)".into(),
        y_from_zero: true,
        x_integer: true,
        ..Chart::default()
    };
    if s.model.is_some() {
        for (p, v) in &by_score {
            score.series.push(Series {
                name: p.clone(),
                points: v.clone(),
                style: Style::LinePoints,
            });
        }
    }
    let mut sec = Section::new("trials", "Across trials");
    if s.model.is_some() {
        sec.push(Block::plot(
            "audit_abnormality_per_trial",
            score,
            "With the model: the largest one-step abnormality score of the recorded worker in each trial (the safe-stop rule acts above a_th,2).",
        ));
    }
    sec.push(Block::Plots(vec![
        Plot {
            name: "audit_separation_per_trial".into(),
            chart: sep,
            caption: "The smallest separation of each trial, per participant.".into(),
        },
        Plot {
            name: "audit_waiting_per_trial".into(),
            chart: wait,
            caption: "The longest wait of each trial's served deliveries, per participant.".into(),
        },
    ]));
    Some(sec)
}

/// Recordings whose abnormality series is drawn (the highest scores first).
const SCORED: usize = 6;

/// With a model: the abnormality score over time of the recordings that
/// scored highest, against the safe-stop threshold, with the would-be stops.
fn abnormality_section(dir: &Path, s: &AuditSummary) -> Result<Option<Section>> {
    if s.model.is_none() {
        return Ok(None);
    }
    let mut recs: Vec<&RecordingAudit> = s
        .recordings
        .iter()
        .filter(|r| r.max_abnormality_d2.is_some())
        .collect();
    recs.sort_by(|a, b| b.max_abnormality_d2.total_cmp_opt(&a.max_abnormality_d2));
    let mut plots = Vec::new();
    for (k, r) in recs.iter().take(SCORED).enumerate() {
        let path = dir
            .join("abnormality")
            .join(&r.partition)
            .join("part.parquet");
        let df = read_parquet(&path, AUDIT_FORMAT, AUDIT_SCHEMA)?;
        let (t, d2) = (
            f64_column(&df, "t_s", &path)?,
            f64_column(&df, "d2", &path)?,
        );
        let person = df
            .column("person")
            .with_context(|| format!("{}: no column person", path.display()))?
            .str()?
            .clone();
        let mut by: std::collections::BTreeMap<String, Points> = Default::default();
        for i in 0..t.len() {
            by.entry(person.get(i).unwrap_or("").to_string())
                .or_default()
                .push((t[i], d2[i]));
        }
        let stops: Vec<String> = r
            .safe_stops
            .iter()
            .map(|st| match st.end_s {
                Some(e) => format!("{:.2}-{e:.2} s", st.start_s),
                None => format!("{:.2} s to the end", st.start_s),
            })
            .collect();
        plots.push(Plot {
            name: format!("audit_abnormality_{}", k + 1),
            chart: Chart {
                title: format!("{} abnormality", r.partition),
                x_label: "time (s)".into(),
                y_label: "D_M^2 (one step ahead)".into(),
                series: by
                    .into_iter()
                    .map(|(name, points)| Series {
                        name,
                        points,
                        style: Style::Line,
                    })
                    .collect(),
                references: s
                    .abnormality_threshold_d2
                    .map(|th| vec![Reference::Horizontal(th, format!("a_th,2 = {th:.2}"))])
                    .unwrap_or_default(),
                y_from_zero: true,
                x_integer: false,
            },
            caption: format!(
                "{}: largest score {}; the safe-stop rule would have stopped the robot {}.",
                r.partition,
                fmt_opt(r.max_abnormality_d2, 1),
                if stops.is_empty() {
                    "never".to_string()
                } else {
                    stops.join(", ")
                }
            ),
        });
    }
    if plots.is_empty() {
        return Ok(None);
    }
    let mut sec = Section::new("abnormality", "Abnormality (with the model)");
    for pair in plots.chunks(2) {
        sec.push(Block::Plots(pair.to_vec()));
    }
    Ok(Some(sec))
}

/// Descending order of optional scores (None last).
trait CmpOpt {
    fn total_cmp_opt(&self, other: &Self) -> std::cmp::Ordering;
}

impl CmpOpt for Option<f64> {
    fn total_cmp_opt(&self, other: &Self) -> std::cmp::Ordering {
        match (self, other) {
            (Some(a), Some(b)) => a.total_cmp(b),
            (Some(_), None) => std::cmp::Ordering::Greater,
            (None, Some(_)) => std::cmp::Ordering::Less,
            (None, None) => std::cmp::Ordering::Equal,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A version 1 summary (before the deliveries) still reads.
    #[test]
    fn a_version_1_summary_reads() {
        let v1 = r#"{"format": "coworker.audit-summary", "schema_version": 1,
            "ssm": {}, "body_radius_m": 0.2, "min_separation_m": 0.3,
            "recordings": [{"path": "a.mcap", "partition": "recording=a", "samples": 10,
              "samples_without_robot": 0, "persons": 1, "min_separation_m": 0.5,
              "min_separation_person": "worker", "min_separation_t_s": 1.0,
              "time_below_min_separation_s": 0.0, "findings": 0, "worst_margin_m": null,
              "robot_messages": 40, "robot_clock_skew_s": 0.0, "notes": []}]}"#;
        let s: AuditSummary = serde_json::from_str(v1).expect("v1 reads");
        assert_eq!(s.recordings[0].deliveries, 0);
        assert_eq!(
            s.max_waiting_s,
            crate::cell::TaskParams::default().max_waiting_s
        );
        assert!(s.abnormality_threshold_d2.is_none() && s.recordings[0].safe_stops.is_empty());
    }
}
