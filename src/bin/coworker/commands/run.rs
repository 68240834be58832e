//! `run`, `report` and `tune`: a run directory's chain, page and tuning.

use crate::cli::{ReportArgs, RunArgs, SettleArgs, TuneArgs};
use crate::progress::Bar;
use anyhow::Result;
use coworker::pipeline::report::{Report, ReportSummary};
use coworker::pipeline::{run::Run, tune::Tune, Outcome};

pub fn run(a: RunArgs) -> Result<Outcome> {
    let p = Run {
        dataset: a.dataset,
        out: a.out,
        cell: a.cell,
        seed: a.seed,
        learner: a.learner.into(),
        sweep: a.sweep,
        force: a.force,
        verbose: a.verbose,
        allow_outside_paths: a.allow_outside_paths,
        worker: a.who.into(),
        shard: a
            .shard
            .unwrap_or(coworker::pipeline::shard::ShardSpec::WHOLE),
    };
    let s = coworker::pipeline::run::run(&p, &Bar::new("simulate"))?;
    match &s.report {
        Some(r) => {
            print_summary(r);
            println!(
                "run written to {} (report: {})",
                s.dir.display(),
                r.index.display()
            );
        }
        None if s.shard.count > 1 => println!(
            "shard {} written to {} (participants: {}; {} stages computed, {} up to date); \
             once every shard is done: coworker report {}",
            s.shard,
            s.dir.display(),
            if s.participants.is_empty() { "none".into() } else { s.participants.join(", ") },
            s.computed,
            s.skipped,
            s.dir.display()
        ),
        None => println!(
            "nothing to do: the run in {} is complete and up to date ({} stages skipped); report: {}",
            s.dir.display(),
            s.skipped,
            s.dir.join("report/index.html").display()
        ),
    }
    if s.report.is_some() && s.skipped > 0 {
        println!("{} stages up to date, {} computed", s.skipped, s.computed);
    }
    println!("every stage's lines: {}", s.log.display());
    Ok(s.outcome)
}

pub fn report(a: ReportArgs) -> Result<Outcome> {
    let s = coworker::pipeline::report::run(&Report {
        run_dir: a.run_dir,
        out: a.out,
        compare: a.compare,
        lines: Default::default(),
    })?;
    print_summary(&s);
    Ok(s.outcome)
}

pub fn tune(a: TuneArgs) -> Result<Outcome> {
    coworker::pipeline::tune::run(&Tune {
        run_dir: a.run_dir,
        require_min_distance: a.require_min_distance,
        out: a.out,
        force: a.force,
        lines: Default::default(),
    })
}

pub fn settle(a: SettleArgs) -> Result<Outcome> {
    coworker::pipeline::settle::run(&coworker::pipeline::settle::Settle {
        cell: a.cell,
        position: a.position,
        walks_m: a.walk,
        offsets_m: a.offsets,
        ws: a.w,
        sigmas_m: a.sigma,
        duration_s: a.duration_s,
        out: a.out,
        force: a.force,
        lines: Default::default(),
    })
}

/// The verdict, the requirements and the headline.
fn print_summary(s: &ReportSummary) {
    println!("Overall: {}", s.verdict);
    println!("{}", s.requirements.markdown().trim_end());
    println!();
    println!("{}", s.headline.markdown().trim_end());
}
