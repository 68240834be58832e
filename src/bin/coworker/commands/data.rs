//! `inspect`, `synth` and `learn`.

use crate::cli::{AuditArgs, CsvArgs, ExportArgs, InspectArgs, LearnArgs, SynthArgs};
use crate::progress::Bar;
use anyhow::Result;
use coworker::pipeline::{inspect::Inspect, learn::Learn, synth::Synth, Outcome};

pub fn inspect(a: InspectArgs) -> Result<Outcome> {
    let p = Inspect {
        paths: a.paths,
        cell: a.cell,
        topic: a.topic,
        json: a.json,
        samples: a.samples,
        csv: csv_spec(&a.csv),
        allow_outside_paths: a.allow_outside_paths,
        worker: a.who.into(),
        schema: a.schema,
        topics: a.topics,
        lines: Default::default(),
    };
    coworker::pipeline::inspect::run(&p, &mut std::io::stdout().lock(), &Bar::new("inspect"))
}

pub fn synth(a: SynthArgs) -> Result<Outcome> {
    let p = Synth {
        cell: a.cell,
        out: a.out,
        seed: a.seed,
        participants: a.participants,
        regular: a.regular,
        irregular: a.irregular,
        noise_m: a.noise_m,
        novice_spread: a.novice_spread,
        novice_berth_m: a.novice_berth_m,
        habituation_trials: a.habituation_trials,
        patterns: a.patterns,
        name: a.name,
        force: a.force,
        lines: Default::default(),
    };
    coworker::pipeline::synth::run(&p, &Bar::new("synth"))
}

pub fn learn(a: LearnArgs) -> Result<Outcome> {
    let p = Learn {
        dataset: a.dataset,
        participant: a.participant,
        trials: a.trials,
        out: a.out,
        cell: a.cell,
        seed: a.seed,
        init_components: a.init_components,
        learner: a.learner.into(),
        batch: a.batch,
        force: a.force,
        allow_outside_paths: a.allow_outside_paths,
        worker: a.who.into(),
        lines: Default::default(),
    };
    coworker::pipeline::learn::run(&p, &Bar::new("learn"))
}

pub fn export(a: ExportArgs) -> Result<Outcome> {
    let p = coworker::pipeline::export::Export {
        recordings: a.recordings,
        paths: a.paths,
        person_id: a.person_id,
        person_id_divisor: a.person_id_divisor,
        out: a.out,
        force: a.force,
        allow_outside_paths: a.allow_outside_paths,
        lines: Default::default(),
    };
    coworker::pipeline::export::run(&p, &Bar::new("export"))
}

/// The library's CSV layout.
fn csv_spec(a: &CsvArgs) -> coworker::io::csv_track::CsvSpec {
    coworker::io::csv_track::CsvSpec {
        time_column: a.csv_time.clone(),
        frame_column: a.csv_frame.clone(),
        frame_rate_hz: a.csv_fps,
        x_column: a.csv_x.clone(),
        y_column: a.csv_y.clone(),
        id_column: (!a.csv_id.is_empty()).then(|| a.csv_id.clone()),
        person: a.csv_person.clone(),
        delimiter: b',',
    }
}

pub fn audit(a: AuditArgs) -> Result<Outcome> {
    let p = coworker::pipeline::audit::Audit {
        inputs: a.inputs,
        cell: a.cell,
        out: a.out,
        force: a.force,
        model: a.model,
        viz: a.viz,
        worker: a.who.into(),
        allow_outside_paths: a.allow_outside_paths,
        lines: Default::default(),
        shard: a
            .shard
            .unwrap_or(coworker::pipeline::shard::ShardSpec::WHOLE),
    };
    coworker::pipeline::audit::run(&p, &Bar::new("audit"))
}
