//! The report's sections. Each is a [`ReportSection`]: it reads the loaded
//! run and the shared [`Facts`] and returns a page section of tables and
//! plots. [`default_sections`] is the page's order; a feature adds its own
//! section by implementing the trait and registering it there.

use super::data::{
    abnormality_auc, abnormality_rows, censored_waits, f64_column, fmt_num, sweep, ModeDistances,
    Pair, Run, SimRow,
};
use super::{Buf, Facts, ReportSection};
use crate::io::table::read_parquet;
use crate::report::chart::{Chart, Reference, Series, Style};
use crate::report::page::{Block, Plot, Section};
use crate::report::{fmt_opt, mean, Table};
use anyhow::Result;
use std::path::PathBuf;

/// The page's sections in order.
pub fn default_sections() -> Vec<Box<dyn ReportSection>> {
    vec![
        Box::new(Verdict),
        Box::new(Findings),
        Box::new(Participants),
        Box::new(PaperComparisons),
        Box::new(Abnormality),
        Box::new(Robot),
    ]
}

/// A section built by one function.
macro_rules! section {
    ($ty:ident, $id:literal, $title:literal, $build:ident) => {
        #[doc = concat!("The section \"", $title, "\".")]
        pub struct $ty;
        impl ReportSection for $ty {
            fn id(&self) -> &'static str {
                $id
            }
            fn build(&self, run: &Run, facts: &Facts) -> Result<Option<Section>> {
                let mut o = Buf(Section::new($id, $title));
                $build(run, facts, &mut o)?;
                Ok(Some(o.0))
            }
        }
    };
}

section!(Verdict, "verdict", "Verdict", verdict);
section!(Findings, "findings", "Safety findings", findings);
section!(Participants, "participants", "Participants", participants);
section!(PaperComparisons, "paper", "The paper's comparisons", paper);
section!(
    Abnormality,
    "abnormality",
    "Abnormality and safe stops",
    abnormality
);
section!(Robot, "robot", "Modes, solver, separation", robot);

/// The requirements, the two overview plots (closest approach and waiting
/// per trial against their limits) and the headline numbers.
fn verdict(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let (w_cell, min_sep, tp) = (facts.w_cell, facts.min_sep, &facts.tp);
    o.table("requirements", "Requirements", &facts.requirements, "Pass/fail against the cell's [task] requirements (min_separation_m, max_waiting_s), on the configured system (predicted variance at the cell's w).")?;
    let main = |r: &&SimRow| r.avoidance == "predicted" && r.w == w_cell && r.group != "sweep";
    let participants: Vec<&String> = run.curves.keys().collect();
    let mut closest = Chart {
        title: "Closest approach per trial".into(),
        x_label: "trial".into(),
        y_label: "min distance, end point or elbow (m)".into(),
        references: vec![Reference::Horizontal(
            min_sep,
            format!("required {min_sep} m"),
        )],
        y_from_zero: true,
        x_integer: true,
        ..Chart::default()
    };
    let mut waits = Chart {
        title: "Waiting per delivery, regular trials".into(),
        x_label: "trial".into(),
        y_label: "waiting time (s)".into(),
        references: vec![Reference::Horizontal(
            tp.max_waiting_s,
            format!("max {} s", tp.max_waiting_s),
        )],
        y_from_zero: true,
        x_integer: true,
        ..Chart::default()
    };
    let mut unfinished = Vec::new();
    for p in &participants {
        let rs: Vec<&SimRow> = run
            .sims
            .iter()
            .filter(main)
            .filter(|r| &&r.participant == p)
            .collect();
        let mut pts: Vec<(f64, f64)> = rs
            .iter()
            .map(|r| {
                let d = r
                    .segments
                    .iter()
                    .map(|g| g.min_end.min(g.min_elbow))
                    .fold(f64::INFINITY, f64::min);
                (r.trial as f64, if d.is_finite() { d } else { f64::NAN })
            })
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        closest.series.push(Series {
            name: (*p).clone(),
            points: pts,
            style: Style::Points,
        });
        let mut wp = Vec::new();
        for r in rs.iter().filter(|r| !r.irregular) {
            for g in &r.segments {
                if let Some(w) = g.waiting_s {
                    wp.push((r.trial as f64, w));
                }
            }
            // An unfinished delivery waits at least until the worker leaves.
            let done: Vec<f64> = r.segments.iter().filter_map(|g| g.waiting_s).collect();
            for w in censored_waits(&r.segments) {
                if !done.contains(&w) {
                    unfinished.push((r.trial as f64, w));
                }
            }
        }
        waits.series.push(Series {
            name: (*p).clone(),
            points: wp,
            style: Style::Points,
        });
    }
    if !unfinished.is_empty() {
        waits.series.push(Series {
            name: "unfinished (at least)".into(),
            points: unfinished,
            style: Style::Points,
        });
    }
    o.0.push(Block::Plots(vec![
        Plot {
            name: "overview_closest".into(),
            chart: closest,
            caption: format!("Each point a trial (predicted variance, w = {w_cell}, learning and test trials): the smallest distance between the worker and the end point or elbow while the robot delivered, against the required {min_sep} m."),
        },
        Plot {
            name: "overview_waiting".into(),
            chart: waits,
            caption: format!("Each point a delivery of a regular trial: the worker's waiting time against the cell's {} s; an unfinished delivery is drawn at the time from the worker's arrival to leaving (a lower bound on its wait).", tp.max_waiting_s),
        },
    ]));
    let mut hl = Table::new(&["metric", "value"]);
    for (k, v) in &facts.head.rows {
        hl.push(vec![k.clone(), fmt_num(*v)]);
    }
    o.table("headline", "Headline", &hl, "Summary of the run.")?;
    if let Some((dir, oh)) = &facts.compare {
        let mut t = Table::new(&["metric", "this run", "compared run", "difference"]);
        for (k, v) in &facts.head.rows {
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
                dir.display()
            ),
        )?;
    }
    Ok(())
}

/// Each finding with its distance over time, closest first, then every
/// finding in one table.
fn findings(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let (w_cell, min_sep) = (facts.w_cell, facts.min_sep);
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
    for fd in &facts.findings {
        let r = &run.sims[fd.sim];
        let iv = &fd.interval;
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
    if facts.findings.is_empty() {
        o.0.push(Block::Text(format!(
            "No interval below {min_sep} m while the robot moved, in any mode at w = {w_cell}."
        )));
    } else {
        // The configured system's findings first, then the closest.
        let mut order: Vec<usize> = (0..facts.findings.len()).collect();
        order.sort_by(|&a, &b| {
            let (fa, fb) = (&facts.findings[a], &facts.findings[b]);
            let main = |i: usize| run.sims[i].avoidance != "predicted";
            (main(fa.sim), fa.interval.min_value)
                .partial_cmp(&(main(fb.sim), fb.interval.min_value))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        let shown = order.len().min(MAX_FINDING_PLOTS);
        o.0.push(Block::Text(format!(
            "{} intervals below {min_sep} m at w = {w_cell} ({} with the configured predicted variance); the {shown} closest are plotted, every one is in the table below.",
            facts.findings.len(),
            facts.main_findings
        )));
        let plots: Vec<Plot> = order[..shown]
            .iter()
            .enumerate()
            .map(|(rank, &i)| {
                let fd = &facts.findings[i];
                let r = &run.sims[fd.sim];
                let iv = &fd.interval;
                Plot {
                    name: format!("finding_{}", rank + 1),
                    chart: Chart {
                        title: format!("{} trial {}, {}", r.participant, r.trial, r.avoidance),
                        x_label: "time (s)".into(),
                        y_label: "end point or elbow to worker (m)".into(),
                        series: vec![Series { name: "separation".into(), points: fd.window.clone(), style: Style::Line }],
                        references: vec![Reference::Horizontal(min_sep, format!("{min_sep} m"))],
                        y_from_zero: true,
                        x_integer: false,
                    },
                    caption: format!(
                        "{} ({}): below {min_sep} m from {:.2} to {:.2} s, closest {:.3} m at {:.2} s{}.",
                        r.recording,
                        if r.irregular { "irregular" } else { "regular" },
                        iv.start_s, iv.end_s, iv.min_value, iv.min_at_s,
                        r.viz_file.as_ref().map(|v| format!("; replay {v}, seek to {:.2} s", iv.min_at_s)).unwrap_or_default()
                    ),
                }
            })
            .collect();
        for pair in plots.chunks(2) {
            o.0.push(Block::Plots(pair.to_vec()));
        }
    }
    o.table(
        "findings",
        "Safety findings: separation below the requirement",
        &find,
        &format!("Every interval where the end point or the elbow was closer than {min_sep} m to the worker's observed position while the robot was moving (delivering or returning), at the cell's w. Times are seconds from the recording's first sample, which is the log time of the replay (`replay`, a viz.mcap for Foxglove: worker, predicted 2-sigma ellipses, plan, arm, events): open it and seek to `min_at_s`."),
    )?;
    Ok(())
}

/// Findings plotted one by one (the table has them all).
const MAX_FINDING_PLOTS: usize = 6;

fn participants(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    waiting(run, facts, o)?;
    prediction(run, facts, o)
}

fn paper(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    fig18(run, facts, o)?;
    wtrade(run, facts, o)?;
    paths(run, facts, o)
}

fn abnormality(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    abn(run, facts, o)?;
    safe_stops(run, facts, o)
}

fn robot(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    modes(run, facts, o)?;
    solver(run, facts, o)?;
    separation(run, facts, o)
}

/// Waiting time per participant, trial and segment (Figs. 12-14).
fn waiting(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let (w_cell, tp) = (facts.w_cell, &facts.tp);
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
    causes(run, o)?;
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
            x_integer: true,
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
    Ok(())
}

/// Learning curves, prediction accuracy and calibration.
fn prediction(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let _ = facts;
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
        x_integer: true,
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
    let mut by: std::collections::BTreeMap<&str, Vec<&str>> = Default::default();
    for (p, l) in &run.learners {
        by.entry(match l {
            crate::predict::model::Learner::Paper => "the paper's Alg. 2",
            crate::predict::model::Learner::Robust => "the robust online learner",
        })
        .or_default()
        .push(p);
    }
    let learned: Vec<String> = by
        .iter()
        .map(|(l, ps)| format!("{} by {l}", ps.join(", ")))
        .collect();
    let note = format!(
        "Before each update, the next learning trial predicted by the current model: ADE at 1 and 2 s, 95 % ellipse coverage at 1 s, median NLL. Models learned: {}.",
        learned.join("; ")
    );
    o.table(
        "learning_curve",
        "Learning curves (prequential)",
        &lc,
        &note,
    )?;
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
    Ok(())
}

/// Minimum distance per irregular trial (Fig. 18).
fn fig18(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let w_cell = facts.w_cell;
    let pairs = &facts.pairs;
    // Minimum distance per irregular trial (Fig. 18).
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
    for p in pairs {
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
        x_integer: false,
    };
    o.plot("min_distance_irregular", &fig18("Minimum distance, irregular trials (Fig. 18)", &|p| (Some(p.predicted), Some(p.constant), p.matched.map(|m| m.0))), "Each point an irregular trial against a constant-variance baseline (the cell's Sigma_const, and Sigma_const matched to the predictor); above the diagonal the predicted variance kept the worker farther away.")?;
    o.plot("min_distance_irregular_walk", &fig18("Minimum distance on the irregular walk, before the arrival (Fig. 18)", &|p| p.walk), "As the plot before, over the trial's first delivery (Start -> Task 1, where the irregular patterns are performed) before the worker's arrival at the task: the irregular walk without the handover that follows it.")?;
    Ok(())
}

/// Unfinished deliveries by cause, per simulated group, mode and w.
fn causes(run: &Run, o: &mut Buf) -> Result<()> {
    use crate::sim::cause::Cause;
    use std::collections::BTreeMap;
    let mut head = vec!["group", "avoidance", "w", "deliveries", "unfinished"];
    head.extend(Cause::ALL.iter().map(|c| c.name()));
    head.push("unclassified");
    let mut t = Table::new(&head);
    // (group, avoidance, w as bits for ordering) -> (deliveries, unfinished,
    // per-cause counts with the unclassified last).
    const N: usize = Cause::ALL.len();
    type Counts = (usize, usize, [usize; N + 1]);
    let mut by: BTreeMap<(String, String, u64), Counts> = BTreeMap::new();
    for r in &run.sims {
        let e = by
            .entry((r.group.clone(), r.avoidance.clone(), r.w.to_bits()))
            .or_insert((0, 0, [0; N + 1]));
        for g in &r.segments {
            e.0 += 1;
            if g.waiting_s.is_some() {
                continue;
            }
            e.1 += 1;
            let i = g
                .cause
                .as_deref()
                .and_then(Cause::from_name)
                .and_then(|c| Cause::ALL.iter().position(|x| *x == c))
                .unwrap_or(N);
            e.2[i] += 1;
        }
    }
    for ((group, av, w), (n, un, counts)) in by {
        let mut row = vec![
            group,
            av,
            format!("{}", f64::from_bits(w)),
            n.to_string(),
            un.to_string(),
        ];
        row.extend(counts.iter().map(|c| c.to_string()));
        t.push(row);
    }
    o.table("unfinished_causes", "Unfinished deliveries by cause", &t, "Every simulated group (learning trials, test trials, the w sweep, ...), avoidance mode and w: deliveries, those missed or unfinished, and why, from the closed loop's solver and state records, the first class that holds in this order: safe_stop (the arm braked for a safe stop), late_start (the delivery started after the worker had arrived), worker_left_early (the worker's stay ended before even a time-optimal movement under the joint speed and acceleration limits, from the arm's state at the start, could have finished; segments.csv min_motion_s), joint_limit (held at a joint's hard stop, or plans on the joint-limit hinge, for 10 % or more of the delivery), potential (over the last ten solves after the arrival, 0.3 s, the Mahalanobis potential was half or more of the optimised cost: it held the arm back from the target), stalled (at rest away from the target for 0.3 s or more), slow (still on its way when the worker left), recording_ended. unclassified: files written before causes were recorded.")
}

/// The w trade-off (Fig. 10).
fn wtrade(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let min_sep = facts.min_sep;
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
    for sp in sweep(run) {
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
            x_integer: false,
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
            x_integer: false,
        },
        "Mean over irregular test trials of the minimum end-point distance, per w.",
    )?;
    Ok(())
}

/// Fig. 16/17 equivalents on the most critical irregular trial.
fn paths(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let (w_cell, min_sep) = (facts.w_cell, facts.min_sep);
    let pairs = &facts.pairs;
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
    Ok(())
}

/// The abnormality score per trial and over time.
fn abn(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let _ = facts;
    // Abnormality score.
    let ab = abnormality_rows(run);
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
        fmt_opt(abnormality_auc(run), 3)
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
    Ok(())
}

/// Safe stops (test trials simulated with --safe-stop).
fn safe_stops(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let (w_cell, tp) = (facts.w_cell, &facts.tp);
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
    Ok(())
}

/// Avoidance modes against each other on the test trials.
fn modes(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let (w_cell, min_sep) = (facts.w_cell, facts.min_sep);
    let finding_count = &facts.finding_count;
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
    Ok(())
}

/// Solver statistics.
fn solver(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let _ = facts;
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
    Ok(())
}

/// Separation time and contacts per delivery.
fn separation(run: &Run, facts: &Facts, o: &mut Buf) -> Result<()> {
    let (min_sep, tp) = (facts.min_sep, &facts.tp);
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
    Ok(())
}
