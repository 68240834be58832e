//! The pipeline: every command's work as a library call over checked
//! parameters (the `coworker` binary parses flags, calls one function here
//! and prints its summary). Each stage reads its inputs through the typed
//! files of [`files`] and writes its outputs atomically; progress goes to an
//! [`Observe`](crate::Observe), detail lines to a [`Lines`] sink.

pub mod audit;
pub mod export;
pub mod files;
pub mod inspect;
pub mod learn;
pub mod partitions;
pub mod plan;
pub mod predict;
pub mod report;
pub mod run;
pub mod settle;
pub mod shard;
pub mod simulate;
pub mod synth;
pub mod tune;

use crate::cell::Cell;
use crate::io::manifest::{parse_indices, Manifest, Role, Selection, Trial};
use crate::io::model_file::ModelFile;
use crate::io::recording::{read_worker, ReadOptions};
use crate::io::untrusted::PathPolicy;
use crate::predict::gmr::RolloutMode;
use crate::predict::model::Predictor;
use crate::track::Resampled;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// How a stage finished (the binary maps it to exit codes 0 and 3; errors are 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Everything as expected.
    Ok,
    /// Finished, but something was skipped, salvaged or did not converge.
    Warnings,
}

impl Outcome {
    /// `Warnings` when `warned`.
    pub fn from_warned(warned: bool) -> Self {
        if warned {
            Self::Warnings
        } else {
            Self::Ok
        }
    }
}

/// A progress observer that can be shared by parallel work.
pub type Progress<'a> = &'a (dyn crate::Observe + Sync);

/// The rollout mode of the worker prediction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Alg. 1 as printed (mean fed back).
    Paper,
    /// Covariance propagated through the rollout.
    MomentMatching,
    /// Moment matching with the model's per-horizon covariance calibration.
    Calibrated,
    /// Moment matching with the covariances inflated by the recent one-step
    /// innovations (beyond the paper).
    Adaptive,
}

/// Sigma_const of the constant-variance baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SigmaConst {
    /// This std per axis, m.
    Std(f64),
    /// The predictor's median predicted std on the regular trials it learned.
    Matched,
}

/// Who the worker is in the recordings, overriding the cell's `[sensor]`
/// keys of the same names (`--worker`, `--person-id`, ...).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorkerFlags {
    /// The worker as a message path (`sensor.worker`).
    pub worker: Option<String>,
    /// The person-id path (`sensor.person_id`).
    pub person_id: Option<String>,
    /// The id divisor (`sensor.person_id_divisor`).
    pub person_id_divisor: Option<i64>,
    /// Which person (`sensor.person`: an id or `auto`).
    pub person: Option<String>,
    /// First message read: seconds from the recording's first message, or RFC 3339.
    pub start: Option<String>,
    /// Last message read, the same way.
    pub end: Option<String>,
}

impl WorkerFlags {
    /// The time window of `--start` / `--end`.
    pub fn window(&self) -> Result<crate::io::recording::TimeWindow> {
        use crate::io::recording::{Bound, TimeWindow};
        let b = |v: &Option<String>, flag: &str| {
            v.as_deref()
                .map(Bound::parse)
                .transpose()
                .map_err(|e| anyhow::anyhow!("{flag}: {e}"))
        };
        Ok(TimeWindow {
            start: b(&self.start, "--start")?,
            end: b(&self.end, "--end")?,
        })
    }

    /// The cell with these overrides, checked again.
    pub fn apply(&self, cell: Cell) -> Result<Cell> {
        if self.worker.is_none()
            && self.person_id.is_none()
            && self.person_id_divisor.is_none()
            && self.person.is_none()
        {
            return Ok(cell);
        }
        let mut p = cell.params().clone();
        let s = &mut p.sensor;
        if self.worker.is_some() {
            s.worker = self.worker.clone();
        }
        if self.person_id.is_some() {
            s.person_id = self.person_id.clone();
        }
        if self.person_id_divisor.is_some() {
            s.person_id_divisor = self.person_id_divisor;
        }
        if self.person.is_some() {
            s.person = self.person.clone();
        }
        p.check().context("--worker / --person-id / --person")
    }
}

/// What `predict`, `plan` and `simulate` run on.
#[derive(Debug, Clone)]
pub struct ModelRun {
    /// Model snapshot written by `learn`.
    pub model: PathBuf,
    /// Dataset the trials come from (manifest, cell, ground truth).
    pub dataset: PathBuf,
    /// Trial indices of the model's participant (default: its test trials).
    pub trials: Option<String>,
    /// Cell file (default: the dataset's cell.toml).
    pub cell: Option<PathBuf>,
    /// Read paths that lie outside the dataset or bag directory.
    pub allow_outside_paths: bool,
    /// Who the worker is (overrides of the cell's `[sensor]`).
    pub worker: WorkerFlags,
    /// Where detail lines go.
    pub lines: Lines,
}

/// What `predict`, `plan` and `simulate` start from: a model snapshot, its
/// dataset, the cell and the selected trials of the model's participant.
pub struct ModelInputs {
    /// The snapshot.
    pub model: ModelFile,
    /// The predictor it holds, checked against the cell.
    pub predictor: Predictor,
    /// The dataset directory.
    pub root: PathBuf,
    /// The cell.
    pub cell: Cell,
    /// Selected trials: `--trials` indices, else the participant's test trials.
    pub trials: Vec<Trial>,
    /// `--allow-outside-paths`.
    pub paths: PathPolicy,
    /// `--start` / `--end`.
    pub window: crate::io::recording::TimeWindow,
    /// Where detail lines go.
    pub lines: Lines,
}

impl ModelInputs {
    /// Loads everything, with errors naming the file.
    pub fn load(a: &ModelRun) -> Result<Self> {
        let (model, dataset, cell, trials) =
            (&a.model, &a.dataset, a.cell.as_deref(), a.trials.as_deref());
        let mf = ModelFile::read(model)?;
        let (m, mpath) = Manifest::load_with(dataset, path_policy(a.allow_outside_paths))
            .context("reading the dataset manifest")?;
        let root = mpath.parent().map(PathBuf::from).unwrap_or_default();
        let cell = a
            .worker
            .apply(load_cell(dataset_cell(cell, Some(&root)).as_deref())?)?;
        let predictor = mf.predictor(&cell, model)?;
        let indices = trials
            .map(parse_indices)
            .transpose()
            .map_err(anyhow::Error::msg)?;
        let sel = Selection {
            participant: Some(mf.participant.clone()),
            indices: indices.clone(),
        };
        let trials = m
            .select(&sel, &mpath)?
            .into_iter()
            .filter(|t| indices.is_some() || t.role == Role::Test)
            .cloned()
            .collect();
        Ok(Self {
            model: mf,
            predictor,
            root,
            cell,
            trials,
            paths: path_policy(a.allow_outside_paths),
            window: a.worker.window()?,
            lines: a.lines.clone(),
        })
    }

    /// Reads and prepares a trial's worker track (resampled, gaps split);
    /// true when reading or cleaning warned.
    pub fn track(&self, rel: &str) -> Result<(Resampled, bool)> {
        self.track_at(rel).map(|(r, w, _)| (r, w))
    }

    /// [`Self::track`] and the recording's time origin (ns of the track's
    /// time 0).
    pub fn track_at(&self, rel: &str) -> Result<(Resampled, bool, i64)> {
        let s = &self.cell.params().sensor;
        let mut opts = ReadOptions::from_cell(&self.cell);
        opts.paths = self.paths;
        opts.window = self.window;
        let w =
            read_worker(&self.root.join(rel), &opts).with_context(|| format!("reading {rel}"))?;
        let (r, issues) = w.prepare(s.dt_s, s.max_gap_periods);
        Ok((r, issues.iter().any(|i| i.is_warning()), w.origin_ns))
    }
}

impl From<Mode> for RolloutMode {
    fn from(m: Mode) -> Self {
        match m {
            Mode::Paper => RolloutMode::Paper,
            Mode::MomentMatching | Mode::Calibrated | Mode::Adaptive => RolloutMode::MomentMatching,
        }
    }
}

/// The forecaster of a rollout mode: the compiled GMR, and for
/// `calibrated` its covariances scaled by the model's calibration (scale 1
/// where the model has none: a schema-1 file or a one-trial model).
///
/// A model without GMR units (the untrained snapshot, `model_trial_00.json`)
/// forecasts with [`crate::predict::model::Untrained`] in every mode.
pub fn forecaster(
    p: &crate::predict::model::Predictor,
    calibration: Option<&crate::predict::model::Calibration>,
    mode: Mode,
    cell: &Cell,
) -> Result<Box<dyn crate::predict::model::Forecaster>> {
    if p.is_untrained() {
        return Ok(Box::new(crate::predict::model::Untrained::from_cell(cell)));
    }
    let g = gmr_forecaster(p, mode)?;
    Ok(match mode {
        Mode::Calibrated => Box::new(crate::predict::model::Calibrated::new(g, calibration)),
        Mode::Adaptive => Box::new(crate::predict::model::Adaptive::new(g)),
        _ => Box::new(g),
    })
}

/// The compiled GMR of `p` in `mode`'s rollout, without a calibration or
/// an adaptive wrapper: what [`forecaster`] wraps.
pub fn gmr_forecaster(
    p: &crate::predict::model::Predictor,
    mode: Mode,
) -> Result<crate::predict::model::GmrForecaster> {
    Ok(crate::predict::model::GmrForecaster {
        compiled: p.gmr.compile(1e-9)?,
        mode: RolloutMode::from(mode),
    })
}

/// Loads a cell file, or the built-in defaults when `path` is None.
pub fn load_cell(path: Option<&Path>) -> Result<Cell> {
    match path {
        Some(p) => {
            crate::io::cell_file::load(p).with_context(|| "loading the cell file".to_string())
        }
        None => Ok(crate::cell::CellParams::default().check()?),
    }
}

/// Where a handler's detail lines go. Run alone, a command prints them
/// (results to stdout, notes and warnings to stderr); called by `run`, they
/// go to the run directory's `run.log`, and to stderr too with `-v`, so the
/// main job ends with a short summary instead of pages of lines.
#[derive(Debug, Clone, Default)]
pub struct Lines {
    log: Option<std::sync::Arc<std::sync::Mutex<std::fs::File>>>,
    /// Lines held back for [`Lines::release`] (a unit run in parallel with
    /// others keeps its lines together), each with whether it is a note.
    held: Option<HeldLines>,
    verbose: bool,
}

type HeldLines = std::sync::Arc<std::sync::Mutex<Vec<(bool, String)>>>;

impl Lines {
    /// Lines appended to `path` (created if missing, so a rerun or a
    /// resumed run keeps the earlier lines), echoed to stderr when `verbose`.
    pub fn to_log(path: &Path, verbose: bool) -> Result<Self> {
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        Ok(Self {
            log: Some(std::sync::Arc::new(std::sync::Mutex::new(f))),
            held: None,
            verbose,
        })
    }

    /// Lines that are held until [`Lines::release`] writes them, in order,
    /// to `self`'s destination.
    pub fn held(&self) -> Self {
        Self {
            log: None,
            held: Some(Default::default()),
            verbose: false,
        }
    }

    /// Writes the lines `held` has held (see [`Lines::held`]) through `self`.
    pub fn release(&self, held: &Lines) {
        let lines = held
            .held
            .as_ref()
            .and_then(|h| h.lock().ok().map(|mut v| std::mem::take(&mut *v)))
            .unwrap_or_default();
        for (note, s) in lines {
            if note {
                self.err(&s);
            } else {
                self.out(&s);
            }
        }
    }

    fn hold(&self, note: bool, s: &str) -> bool {
        let Some(h) = &self.held else {
            return false;
        };
        if let Ok(mut v) = h.lock() {
            v.push((note, s.to_string()));
        }
        true
    }

    fn logged(&self, s: &str) -> bool {
        let Some(log) = &self.log else {
            return false;
        };
        if let Ok(mut f) = log.lock() {
            // A log line that cannot be written is not worth failing a run.
            let _ = std::io::Write::write_all(&mut *f, format!("{s}\n").as_bytes());
        }
        if self.verbose {
            eprintln!("{s}");
        }
        true
    }

    /// A result line (stdout when run alone).
    pub fn out(&self, s: &str) {
        if !self.hold(false, s) && !self.logged(s) {
            println!("{s}");
        }
    }

    /// A note or warning (stderr when run alone).
    pub fn err(&self, s: &str) {
        if !self.hold(true, s) && !self.logged(s) {
            eprintln!("{s}");
        }
    }
}

/// The path policy of `--allow-outside-paths`.
pub fn path_policy(allow_outside_paths: bool) -> PathPolicy {
    PathPolicy {
        allow_outside: allow_outside_paths,
    }
}

/// The cell of a dataset directory: `--cell`, else `<dataset>/cell.toml` if present.
pub fn dataset_cell(explicit: Option<&Path>, dataset: Option<&Path>) -> Option<PathBuf> {
    explicit
        .map(Path::to_owned)
        .or_else(|| dataset.map(|d| d.join("cell.toml")).filter(|p| p.is_file()))
}
