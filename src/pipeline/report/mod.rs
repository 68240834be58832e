//! `report`: reads a run directory through the typed run files and writes
//! the safety-review report: `index.html` (verdict and findings first),
//! `report.md`, every table as CSV, Markdown and Parquet in `tables/`, every
//! plot as SVG and PNG in `plots/`.
//!
//! The page is assembled from [`ReportSection`]s ([`sections::default_sections`])
//! over the [`Facts`] computed once per run; a feature that adds to the
//! report adds a section.

pub mod audit;
pub mod data;
pub mod sections;

pub use data::{load, sweep, Run, Seg, SimRow, SweepPoint};

use super::{Lines, Outcome};
use crate::cell::TaskParams;
use crate::io::table::write_parquet;
use crate::report::chart::Chart;
use crate::report::html::csv_cell;
use crate::report::page::{Block, Page, Section, TableFile};
use crate::report::{fmt_opt, BelowInterval, Table};
use anyhow::Result;
use data::{headline, irregular_pairs, Headline, Pair};
use polars::prelude::Column;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Schema version of the report's tables.
const REPORT_SCHEMA: u32 = 1;

/// Seconds of separation shown before and after each finding.
const FINDING_PAD_S: f64 = 4.0;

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

/// One part of the report page.
pub trait ReportSection {
    /// A short stable name (the section's element id).
    fn id(&self) -> &'static str;
    /// The section, or None when the run has nothing for it.
    fn build(&self, run: &Run, facts: &Facts) -> Result<Option<Section>>;
}

/// One interval below the required separation.
#[derive(Debug, Clone)]
pub struct Finding {
    /// Index into [`Run::sims`].
    pub sim: usize,
    /// The interval.
    pub interval: BelowInterval,
    /// (time s, separation m) around it.
    pub window: Vec<(f64, f64)>,
}

/// What several sections share, computed once.
pub struct Facts {
    /// The cell's w.
    pub w_cell: f64,
    /// The required separation, m.
    pub min_sep: f64,
    /// The cell's task requirements.
    pub tp: TaskParams,
    /// The headline numbers.
    pub head: Headline,
    /// The requirements table.
    pub requirements: Table,
    /// `PASS` or `FAIL`.
    pub verdict: &'static str,
    /// Every finding at the cell's w, in run order.
    pub findings: Vec<Finding>,
    /// Findings of the configured system (predicted variance).
    pub main_findings: usize,
    /// Findings per state file.
    pub finding_count: BTreeMap<PathBuf, usize>,
    /// The irregular test trials in both avoidance modes.
    pub pairs: Vec<Pair>,
    /// The run compared against (`--compare`): its directory and headline.
    pub compare: Option<(PathBuf, Headline)>,
}

impl Facts {
    /// Reads the findings from the state files and judges the requirements.
    pub fn of(run: &Run, compare: Option<&Run>) -> Result<Self> {
        let tp = run.cell.params().task.clone();
        let w_cell = run.cell.params().planner.w;
        let min_sep = tp.min_separation_m;
        let mut head = headline(run);
        let (mut findings, mut finding_count, mut main_findings) =
            (Vec::new(), BTreeMap::new(), 0usize);
        for (i, r) in run.sims.iter().enumerate().filter(|(_, r)| r.w == w_cell) {
            let ivs = data::findings(r, min_sep, FINDING_PAD_S)?;
            finding_count.insert(r.sim_file.clone(), ivs.len());
            for (interval, window) in ivs {
                if r.avoidance == "predicted" {
                    main_findings += 1;
                }
                findings.push(Finding {
                    sim: i,
                    interval,
                    window,
                });
            }
        }
        if let Some(r) = head
            .rows
            .iter_mut()
            .find(|r| r.0.starts_with("separation findings"))
        {
            r.1 = Some(main_findings as f64);
        }
        let max_wait = head.get("max waiting, regular trials (s)");
        let missed = head.get("missed or unfinished deliveries");
        let sep_pass = main_findings == 0;
        let wait_pass = max_wait.is_some_and(|m| m <= tp.max_waiting_s) && missed == Some(0.0);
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
            {
                let causes = data::main_causes(run);
                let why = if causes.is_empty() {
                    String::new()
                } else {
                    let list: Vec<String> =
                        causes.iter().map(|(c, n)| format!("{c} {n}")).collect();
                    format!(" ({})", list.join(", "))
                };
                format!(
                    "max {} s, {} missed/unfinished{why}",
                    fmt_opt(max_wait, 3),
                    fmt_opt(missed, 0)
                )
            },
            if wait_pass { "PASS" } else { "FAIL" }.into(),
        ]);
        Ok(Self {
            w_cell,
            min_sep,
            head,
            requirements: pf,
            verdict: if sep_pass && wait_pass {
                "PASS"
            } else {
                "FAIL"
            },
            findings,
            main_findings,
            finding_count,
            pairs: irregular_pairs(run),
            compare: compare.map(|c| (c.dir.clone(), headline(c))),
            tp,
        })
    }

    /// The line under the verdict: each requirement's figure.
    pub fn summary(&self) -> String {
        let h = |k: &str| self.head.get(k);
        format!(
            "Separation: {} interval(s) below {} m with the configured system. Waiting: max {} s (limit {} s), {} of {} deliveries missed or unfinished.",
            self.main_findings,
            self.min_sep,
            fmt_opt(h("max waiting, regular trials (s)"), 3),
            self.tp.max_waiting_s,
            fmt_opt(h("missed or unfinished deliveries"), 0),
            fmt_opt(h("deliveries (predicted, cell w)"), 0),
        )
    }
}

/// What a section builder appends to (the calls of the tables and plots).
pub struct Buf(pub Section);

impl Buf {
    /// Appends a table.
    pub fn table(&mut self, name: &str, title: &str, t: &Table, note: &str) -> Result<()> {
        self.0.push(Block::table(name, title, t.clone(), note));
        Ok(())
    }

    /// Appends a full-width plot.
    pub fn plot(&mut self, name: &str, c: &Chart, caption: &str) -> Result<()> {
        self.0.push(Block::plot(name, c.clone(), caption));
        Ok(())
    }
}

/// Reads the run directory and writes the report.
pub fn run(a: &Report) -> Result<ReportSummary> {
    // A directory of audit shards: merged into audit-summary.json once
    // every shard is done.
    if let Some(s) = crate::pipeline::audit::merge_shards(&a.run_dir)? {
        let path = a.run_dir.join("audit-summary.json");
        let same = std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| serde_json::from_str::<crate::pipeline::audit::AuditSummary>(&t).ok())
            .is_some_and(|old| old == s);
        if !same {
            crate::pipeline::files::write_json(&path, &s)?;
        }
    }
    if a.run_dir.join("audit-summary.json").is_file() {
        if a.compare.is_some() {
            anyhow::bail!(
                "{}: --compare is for run directories, not audits",
                a.run_dir.display()
            );
        }
        let out = a.out.clone().unwrap_or_else(|| a.run_dir.join("report"));
        return audit::render(&a.run_dir, &out, &a.lines);
    }
    // A directory of shards: their run documents merged into run.json once
    // every participant is done.
    // (An unsharded run wrote its own run.json.)
    if crate::pipeline::shard::shard_docs(&a.run_dir)?
        .iter()
        .any(|(_, d)| d.count > 1)
    {
        let doc = crate::pipeline::shard::merge(&a.run_dir)?;
        crate::pipeline::run::write_if_changed(&a.run_dir.join("run.json"), &doc)?;
    }
    let run = load(&a.run_dir)?;
    let out_dir = a.out.clone().unwrap_or_else(|| run.dir.join("report"));
    let other = a.compare.as_deref().map(load).transpose()?;
    let facts = Facts::of(&run, other.as_ref())?;
    let mut page = Page {
        title: run.dir.display().to_string(),
        verdict: facts.verdict.into(),
        summary: facts.summary(),
        written_by: crate::WRITTEN_BY.into(),
        definitions: definitions(&run, &facts),
        // Sorted keys, as the file is written.
        provenance: serde_json::to_string_pretty(&serde_json::to_value(&run.doc)?)?,
        sections: Vec::new(),
    };
    for s in sections::default_sections() {
        if let Some(sec) = s.build(&run, &facts)? {
            page.sections.push(sec);
        }
    }
    let r = page.render()?;
    for t in &r.tables {
        write_table(&out_dir.join("tables"), t)?;
    }
    for p in &r.plots {
        let dir = out_dir.join("plots");
        crate::io::atomic::write_file(&dir.join(format!("{}.svg", p.name)), p.svg.as_bytes())?;
        crate::io::atomic::write_file(&dir.join(format!("{}.png", p.name)), &p.png)?;
    }
    let index = out_dir.join("index.html");
    crate::io::atomic::write_file(&index, r.html.as_bytes())?;
    crate::io::atomic::write_file(&out_dir.join("report.md"), r.markdown.as_bytes())?;
    a.lines
        .out(&format!("report written to {}", index.display()));
    let headline = r
        .tables
        .iter()
        .find(|t| t.name == "headline")
        .map(|t| t.table.clone())
        .unwrap_or_default();
    Ok(ReportSummary {
        verdict: facts.verdict,
        requirements: facts.requirements,
        headline,
        index,
        outcome: Outcome::Ok,
    })
}

/// The terms the page uses.
fn definitions(run: &Run, facts: &Facts) -> Vec<(String, String)> {
    let tp = &facts.tp;
    [
        ("Waiting time", format!("from the worker's arrival at the next working position (eq. 3 holds on the observed position) to the end of the robot's delivery movement (end point within {} m of the eq. 43 target and slower than {} m/s); 0 when the robot is there first.", tp.target_tolerance_m, tp.rest_speed_m_s)),
        ("Minimum distance", "between the robot's end point (also the elbow) and the worker's observed position during the delivery movement.".into()),
        ("Separation finding", format!("an interval where the end point or elbow is closer than {} m to the worker while the robot moves.", facts.min_sep)),
        ("Missed delivery", "the worker reached a later working position before the delivery ended (no waiting time).".into()),
        ("Abnormality score", "squared Mahalanobis distance of the observed position under the one-step-ahead prediction.".into()),
        ("Predicted / constant variance", format!("the planner's potential uses the predictor's covariance, or Sigma_const = ({} m)^2 I on the predicted mean (the paper's baseline).", run.cell.params().planner.sigma_const_m)),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

/// `tables/<name>.{csv,md,parquet}`.
fn write_table(tdir: &Path, t: &TableFile) -> Result<()> {
    let (name, title, table) = (&t.name, &t.title, &t.table);
    let mut csv = String::new();
    let line = |r: &[String]| r.iter().map(|c| csv_cell(c)).collect::<Vec<_>>().join(",");
    let _ = writeln!(csv, "{}", line(&table.header));
    for r in &table.rows {
        let _ = writeln!(csv, "{}", line(r));
    }
    crate::io::atomic::write_file(&tdir.join(format!("{name}.csv")), csv.as_bytes())?;
    crate::io::atomic::write_file(&tdir.join(format!("{name}.md")), t.markdown.as_bytes())?;
    // Parquet: a column is Float64 when every non-empty cell parses, else text.
    let cols: Vec<Column> = table
        .header
        .iter()
        .enumerate()
        .map(|(i, h)| {
            let cells: Vec<&str> = table.rows.iter().map(|r| r[i].as_str()).collect();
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
    Ok(())
}
