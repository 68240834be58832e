//! `coworker synth`: generate a scenario dataset following the paper's protocol.

use super::{load_cell, Lines, Outcome, Progress};
use crate::io::manifest::{InputRef, Label, Manifest, Provenance, Role, TaskSegment, Trial};
use crate::io::{atomic, cdr, rosbag2};
use crate::synth::{self, SynthParams};
use anyhow::{Context, Result};

/// Log time of the first trial: 2026-01-05T09:00:00Z.
const EPOCH_NS: u64 = 1_767_603_600_000_000_000;

/// `synth`'s parameters.
#[derive(Debug, Clone)]
pub struct Synth {
    /// Cell file (default: built-in defaults, written to OUT/cell.toml).
    pub cell: Option<std::path::PathBuf>,
    /// Output dataset directory.
    pub out: std::path::PathBuf,
    /// Random seed.
    pub seed: u64,
    /// Participants.
    pub participants: usize,
    /// Regular trials per participant (the last is the held-back test trial).
    pub regular: usize,
    /// Irregular trials per participant.
    pub irregular: usize,
    /// Tracker noise per axis, m.
    pub noise_m: f64,
    /// Habituation: the novice's extra per-trial variation factor N.
    pub novice_spread: f64,
    /// Habituation: a novice's extra berth away from the arm, m.
    pub novice_berth_m: f64,
    /// Habituation time constant, trials.
    pub habituation_trials: f64,
    /// Irregular patterns in trial order, cycled over the irregular trials.
    pub patterns: Vec<String>,
    /// Dataset name in the manifest (default: the cell's name).
    pub name: Option<String>,
    /// Replace an existing dataset in OUT.
    pub force: bool,
    /// Where the summary line goes.
    pub lines: Lines,
}

/// Generates the dataset: a rosbag2 recording per trial, the manifest and the cell.
pub fn run(a: &Synth, bar: Progress) -> Result<Outcome> {
    let cell = load_cell(a.cell.as_deref())?;
    let params = SynthParams {
        participants: a.participants,
        regular: a.regular,
        irregular: a.irregular,
        patterns: a.patterns.clone(),
        noise_m: a.noise_m,
        novice_spread: a.novice_spread,
        novice_berth_m: a.novice_berth_m,
        habituation_trials: a.habituation_trials,
        seed: a.seed,
        ..SynthParams::default()
    }
    .check()?;
    let manifest_path = a.out.join("manifest.toml");
    if manifest_path.exists() && !a.force {
        anyhow::bail!(
            "{} already exists; pass --force to replace the dataset",
            manifest_path.display()
        );
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    // The dataset carries its cell file (never overwriting the input).
    let cell_out = a.out.join("cell.toml");
    let same = a
        .cell
        .as_ref()
        .is_some_and(|c| std::fs::canonicalize(c).ok() == std::fs::canonicalize(&cell_out).ok());
    if !same {
        let text = match &a.cell {
            Some(c) => {
                std::fs::read_to_string(c).with_context(|| format!("reading {}", c.display()))?
            }
            None => toml::to_string(cell.params())?,
        };
        atomic::write_file(&cell_out, text.as_bytes())
            .with_context(|| format!("writing {}", cell_out.display()))?;
    }
    let trials = synth::generate(&cell, &params);
    let topic = rosbag2::TopicSpec {
        name: cell.params().sensor.worker_topic.clone(),
        type_name: "geometry_msgs/msg/PointStamped".into(),
        definition: cdr::schema::POINT_STAMPED.into(),
    };
    let mut parameters = toml::Table::new();
    parameters.insert("synth".into(), toml::Value::try_from(params.get())?);
    let mut manifest = Manifest::new(
        a.name.as_deref().unwrap_or(&cell.params().name),
        Provenance {
            command: "coworker synth".into(),
            seed: Some(a.seed),
            // Relative to the dataset, so the manifest does not depend on where it was written.
            inputs: vec![InputRef {
                path: "cell.toml".into(),
                ..InputRef::of(&cell_out)
                    .with_context(|| format!("hashing {}", cell_out.display()))?
            }],
            parameters,
        },
    );
    for (n, t) in trials.iter().enumerate() {
        let rel = format!("{}/trial_{:02}", t.participant, t.index);
        let start_ns = EPOCH_NS + (n as u64) * 120_000_000_000;
        let messages: Vec<(usize, u64, Vec<u8>)> = t
            .samples
            .iter()
            .map(|&(ts, x, y)| {
                let ns = start_ns + (ts * 1e9).round() as u64;
                let (sec, nanosec) = cdr::ns_to_time(ns as i64);
                let m = cdr::PointStamped {
                    header: cdr::Header {
                        sec,
                        nanosec,
                        frame_id: "cell".into(),
                    },
                    point: [x, y, 0.0],
                };
                (0, ns, cdr::encode_point_stamped(&m))
            })
            .collect();
        let dir = a.out.join(&rel);
        rosbag2::write_bag(&dir, std::slice::from_ref(&topic), &messages)
            .with_context(|| format!("writing {}", dir.display()))?;
        manifest.trials.push(Trial {
            participant: t.participant.clone(),
            index: t.index,
            label: if t.pattern.is_some() {
                Label::Irregular
            } else {
                Label::Regular
            },
            role: if t.learn { Role::Learn } else { Role::Test },
            path: rel,
            pattern: t.pattern.map(str::to_owned),
            segments: t
                .dwells
                .iter()
                .map(|d| TaskSegment {
                    task: cell.positions()[d.position].name.clone(),
                    start_s: d.start_s,
                    end_s: d.end_s,
                })
                .collect(),
        });
        bar.progress(n as u64 + 1, trials.len() as u64, &manifest.trials[n].path);
    }
    bar.finish();
    atomic::write_file(&manifest_path, manifest.to_toml().as_bytes())
        .with_context(|| format!("writing {}", manifest_path.display()))?;
    let samples: usize = trials.iter().map(|t| t.samples.len()).sum();
    a.lines.out(&format!(
        "wrote {} trials ({} participants, {samples} samples) to {}",
        trials.len(),
        params.get().participants,
        a.out.display()
    ));
    Ok(Outcome::Ok)
}
