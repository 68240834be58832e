//! One module per subcommand; each `run` is arguments -> checked parameters ->
//! one library call -> outputs -> a short summary.

mod inspect;
mod learn;
mod plan;
mod predict;
mod report;
mod run;
mod simulate;
mod synth;
mod tune;

use crate::cli::{AvoidanceArg, Cli, Command, CsvArgs, ModeArg, ModelRunArgs};
use crate::Outcome;
use anyhow::{Context, Result};
use clap::CommandFactory;
use coworker::cell::Cell;
use coworker::io::manifest::{parse_indices, Manifest, Role, Selection, Trial};
use coworker::io::model_file::ModelFile;
use coworker::io::recording::{read_worker, ReadOptions};
use coworker::io::untrusted::PathPolicy;
use coworker::plan::Avoidance;
use coworker::predict::gmr::RolloutMode;
use coworker::predict::model::Predictor;
use coworker::track::{prepare, Resampled};
use std::path::{Path, PathBuf};

/// Dispatches a parsed command line.
pub fn run(cli: Cli) -> Result<Outcome> {
    match cli.command {
        Command::Inspect(a) => inspect::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Learn(a) => learn::run(a),
        Command::Predict(a) => predict::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Report(a) => report::run(a),
        Command::Run(a) => run::run(a),
        Command::Tune(a) => tune::run(a),
        Command::Completions { shell } => {
            clap_complete::generate(
                shell,
                &mut Cli::command(),
                "coworker",
                &mut std::io::stdout(),
            );
            Ok(Outcome::Ok)
        }
    }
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
    /// Where detail lines go.
    pub lines: Lines,
}

impl ModelInputs {
    /// Loads everything, with errors naming the file.
    pub fn load(a: &ModelRunArgs) -> Result<Self> {
        let (model, dataset, cell, trials) =
            (&a.model, &a.dataset, a.cell.as_deref(), a.trials.as_deref());
        let mf = ModelFile::read(model)?;
        let (m, mpath) = Manifest::load_with(dataset, path_policy(a.allow_outside_paths))
            .context("reading the dataset manifest")?;
        let root = mpath.parent().map(PathBuf::from).unwrap_or_default();
        let cell = load_cell(dataset_cell(cell, Some(&root)).as_deref())?;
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
            lines: a.lines.clone(),
        })
    }

    /// Reads and prepares a trial's worker track (resampled, gaps split);
    /// true when reading or cleaning warned.
    pub fn track(&self, rel: &str) -> Result<(Resampled, bool)> {
        let s = &self.cell.params().sensor;
        let mut opts = ReadOptions::from_cell(&self.cell);
        opts.paths = self.paths;
        let w =
            read_worker(&self.root.join(rel), &opts).with_context(|| format!("reading {rel}"))?;
        let (r, issues) = prepare(&w.samples, s.dt_s, s.max_gap_periods);
        Ok((r, issues.iter().chain(&w.issues).any(|i| i.is_warning())))
    }
}

impl From<AvoidanceArg> for Avoidance {
    fn from(a: AvoidanceArg) -> Self {
        match a {
            AvoidanceArg::Predicted => Avoidance::Predicted,
            AvoidanceArg::ConstantVariance => Avoidance::ConstantVariance,
            AvoidanceArg::None => Avoidance::None,
        }
    }
}

impl From<ModeArg> for RolloutMode {
    fn from(m: ModeArg) -> Self {
        match m {
            ModeArg::Paper => RolloutMode::Paper,
            ModeArg::MomentMatching | ModeArg::Calibrated | ModeArg::Adaptive => {
                RolloutMode::MomentMatching
            }
        }
    }
}

/// The forecaster of a rollout mode: the compiled GMR, and for
/// `calibrated` its covariances scaled by the model's calibration (scale 1
/// where the model has none: a schema-1 file or a one-trial model).
///
/// A model without GMR units (the untrained snapshot, `model_trial_00.json`)
/// forecasts with [`coworker::predict::model::Untrained`] in every mode.
pub fn forecaster(
    p: &coworker::predict::model::Predictor,
    calibration: Option<&coworker::predict::model::Calibration>,
    mode: ModeArg,
    cell: &Cell,
) -> Result<Box<dyn coworker::predict::model::Forecaster>> {
    if p.is_untrained() {
        return Ok(Box::new(coworker::predict::model::Untrained::from_cell(
            cell,
        )));
    }
    let g = coworker::predict::model::GmrForecaster {
        compiled: p.gmr.compile(1e-9)?,
        mode: RolloutMode::from(mode),
    };
    Ok(match mode {
        ModeArg::Calibrated => Box::new(coworker::predict::model::Calibrated::new(g, calibration)),
        ModeArg::Adaptive => Box::new(coworker::predict::model::Adaptive::new(g)),
        _ => Box::new(g),
    })
}

/// Loads a cell file, or the built-in defaults when `path` is None.
pub fn load_cell(path: Option<&Path>) -> Result<Cell> {
    match path {
        Some(p) => {
            coworker::io::cell_file::load(p).with_context(|| "loading the cell file".to_string())
        }
        None => Ok(coworker::cell::CellParams::default().check()?),
    }
}

/// Where a handler's detail lines go. Run alone, a command prints them
/// (results to stdout, notes and warnings to stderr); called by `run`, they
/// go to the run directory's `run.log`, and to stderr too with `-v`, so the
/// main job ends with a short summary instead of pages of lines.
#[derive(Debug, Clone, Default)]
pub struct Lines {
    log: Option<std::sync::Arc<std::sync::Mutex<std::fs::File>>>,
    verbose: bool,
}

impl Lines {
    /// Lines into `path` (created or truncated), echoed to stderr when `verbose`.
    pub fn to_log(path: &Path, verbose: bool) -> Result<Self> {
        let f =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        Ok(Self {
            log: Some(std::sync::Arc::new(std::sync::Mutex::new(f))),
            verbose,
        })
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

    /// Whether the command draws its own progress bars (not inside `run`).
    pub fn bars(&self) -> bool {
        self.log.is_none()
    }

    /// A result line (stdout when run alone).
    pub fn out(&self, s: &str) {
        if !self.logged(s) {
            println!("{s}");
        }
    }

    /// A note or warning (stderr when run alone).
    pub fn err(&self, s: &str) {
        if !self.logged(s) {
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

impl CsvArgs {
    /// The library's CSV layout.
    pub fn spec(&self) -> coworker::io::csv_track::CsvSpec {
        coworker::io::csv_track::CsvSpec {
            time_column: self.csv_time.clone(),
            frame_column: self.csv_frame.clone(),
            frame_rate_hz: self.csv_fps,
            x_column: self.csv_x.clone(),
            y_column: self.csv_y.clone(),
            id_column: (!self.csv_id.is_empty()).then(|| self.csv_id.clone()),
            person: self.csv_person.clone(),
            delimiter: b',',
        }
    }
}
