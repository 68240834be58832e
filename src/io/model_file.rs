//! The versioned model file (`coworker.model`, JSON): a snapshot of the learned
//! predictor after a trial, with the parameters and provenance needed to
//! reproduce it. f64 values round-trip exactly (serde_json `float_roundtrip`).
//! Readers probe `{format, schema_version}` first.

use super::atomic;
use super::manifest::Provenance;
use crate::cell::{Cell, PredictorParams};
use crate::predict::gmr::Gmr;
use crate::predict::model::{Calibration, LearnSettings, LearnStats, Predictor};
use crate::predict::working::{WorkingError, WorkingPositionModel};
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The model file's `format`.
pub const FORMAT: &str = "coworker.model";
/// The schema version this build writes and reads.
pub const SCHEMA_VERSION: u32 = 6;

/// The oldest schema this build reads. Migrations on read:
/// - v1 -> v2: v2 added `calibration` (per-horizon covariance scales fitted
///   on prequential rollouts); a v1 file has none and loads with none, so
///   its calibrated rollouts equal the moment-matching ones.
/// - v2 -> v3: v3 added `gmr.frame` and `predictor.gmr_frame` (the GMR's
///   joint vector of positions or of displacements); older files hold
///   positions and load as `absolute`.
/// - v3 -> v4: v4 added `calibration.regions` (the 50/90/95 % region radii
///   per horizon, split-conformal); older files load without them and their
///   calibrated regions are the chi-square ellipses of the scaled
///   covariance, as before.
/// - v4 -> v5: v5 added `learn.learner`, `learn.robust` and `robust_state`
///   (the robust online learner and what it carries between trials); older
///   files were learned by Alg. 2 and load as `paper`.
/// - v5 -> v6: v6 added `gmr.smoothing` and
///   `predictor.input_smoothing_steps` (the GMR's input smoothing window);
///   older files had none and load with 1.
pub const OLDEST_SCHEMA_VERSION: u32 = 1;

/// Why a model file could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelFileError {
    /// Could not read or write.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not JSON of the right shape.
    #[error("{}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// Parser message.
        message: String,
    },
    /// Another kind of file.
    #[error("{}: format is {found:?}, expected {FORMAT:?} (a model snapshot written by `coworker learn`)", path.display())]
    WrongFormat {
        /// The file.
        path: PathBuf,
        /// Format found.
        found: String,
    },
    /// Newer than this build.
    #[error("{}: schema_version {found} is newer than this coworker reads ({SCHEMA_VERSION}); upgrade coworker", path.display())]
    TooNew {
        /// The file.
        path: PathBuf,
        /// Version found.
        found: u32,
    },
    /// Older than any schema this build reads (v1 is the first; missing counts as 0).
    #[error("{}: schema_version {found} (or none) predates schema 1, the oldest this coworker reads; no migration exists from it, so re-run `coworker learn`", path.display())]
    TooOld {
        /// The file.
        path: PathBuf,
        /// Version found.
        found: u32,
    },
    /// The model does not fit the cell.
    #[error("{}: {source}", path.display())]
    Cell {
        /// The file.
        path: PathBuf,
        /// The mismatch.
        source: WorkingError,
    },
    /// The stored trajectory model is inconsistent.
    #[error("{}: trajectory model (gmr): {source}", path.display())]
    Model {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: crate::predict::gmr::GmrError,
    },
    /// Refusing to overwrite.
    #[error("{} already exists; pass --force to replace it", path.display())]
    Exists {
        /// The file.
        path: PathBuf,
    },
}

/// One working-position Gaussian as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkingRecord {
    /// Working-position name.
    pub name: String,
    /// Weight.
    pub pi: f64,
    /// Mean, m.
    pub mean: [f64; 2],
    /// Covariance, row-major, m^2.
    pub cov: [f64; 4],
}

/// A model snapshot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// Schema version.
    pub schema_version: u32,
    /// Writer.
    pub written_by: String,
    /// Inputs (trial recordings with sizes and hashes), command, seed.
    pub provenance: Provenance,
    /// Participant.
    pub participant: String,
    /// Trials learned, in order (dataset-relative paths).
    pub trials_seen: Vec<String>,
    /// Online updates of the GMR so far.
    pub k: u64,
    /// Predictor parameters used (the cell's `[predictor]`).
    pub predictor: PredictorParams,
    /// Learning settings.
    pub learn: LearnSettings,
    /// What the last trial's update did.
    pub last_update: LearnStats,
    /// Working-position GMM.
    pub working_positions: Vec<WorkingRecord>,
    /// Updates of the working-position GMM.
    pub working_updates: u64,
    /// Trajectory GMR.
    pub gmr: Gmr,
    /// Covariance calibration of the moment-matching rollout (schema 2;
    /// absent in schema-1 files and before the second learned trial).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<Calibration>,
    /// The robust learner's effective sample count and outlier buffer
    /// (schema 5; absent for Alg. 2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robust_state: Option<crate::predict::robust::RobustState>,
}

#[derive(Deserialize)]
struct Probe {
    format: Option<String>,
    schema_version: Option<u32>,
}

impl ModelFile {
    /// A snapshot of a predictor.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cell: &Cell,
        p: &Predictor,
        participant: &str,
        trials_seen: Vec<String>,
        provenance: Provenance,
        learn: LearnSettings,
        last_update: LearnStats,
        calibration: Option<Calibration>,
    ) -> Self {
        let working_positions = p
            .working
            .components()
            .iter()
            .zip(cell.positions())
            .map(|(c, w)| {
                let m = c.gauss.mean();
                let s = c.gauss.cov();
                WorkingRecord {
                    name: w.name.clone(),
                    pi: c.pi,
                    mean: [m.x, m.y],
                    cov: [s[(0, 0)], s[(0, 1)], s[(1, 0)], s[(1, 1)]],
                }
            })
            .collect();
        Self {
            format: FORMAT.into(),
            schema_version: SCHEMA_VERSION,
            written_by: crate::WRITTEN_BY.into(),
            provenance,
            participant: participant.into(),
            trials_seen,
            k: p.k,
            predictor: cell.params().predictor.clone(),
            learn,
            last_update,
            working_positions,
            working_updates: p.working.updates(),
            gmr: p.gmr.clone(),
            calibration,
            robust_state: p.robust.clone(),
        }
    }

    /// The predictor for a cell (whose working positions must match).
    pub fn predictor(&self, cell: &Cell, path: &Path) -> Result<Predictor, ModelFileError> {
        let parts: Vec<(f64, Vector2<f64>, Matrix2<f64>)> = self
            .working_positions
            .iter()
            .map(|w| {
                (
                    w.pi,
                    Vector2::from(w.mean),
                    Matrix2::new(w.cov[0], w.cov[1], w.cov[2], w.cov[3]),
                )
            })
            .collect();
        let working = WorkingPositionModel::from_parts(cell, &parts, self.working_updates)
            .map_err(|source| ModelFileError::Cell {
                path: path.to_owned(),
                source,
            })?;
        Ok(Predictor {
            working,
            gmr: self.gmr.clone(),
            k: self.k,
            robust: self.robust_state.clone(),
        })
    }

    /// Parses model JSON, probing the format and version first.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ModelFileError> {
        let parse = |e: serde_json::Error| ModelFileError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        };
        let probe: Probe = serde_json::from_str(text).map_err(parse)?;
        let found = probe.format.unwrap_or_default();
        if found != FORMAT {
            return Err(ModelFileError::WrongFormat {
                path: path.to_owned(),
                found,
            });
        }
        let v = probe.schema_version.unwrap_or(0);
        if v > SCHEMA_VERSION {
            return Err(ModelFileError::TooNew {
                path: path.to_owned(),
                found: v,
            });
        }
        if v < OLDEST_SCHEMA_VERSION {
            return Err(ModelFileError::TooOld {
                path: path.to_owned(),
                found: v,
            });
        }
        let mut m: Self = serde_json::from_str(text).map_err(parse)?;
        // Migrations (see OLDEST_SCHEMA_VERSION): v1 has no calibration.
        if m.schema_version < 2 {
            m.calibration = None;
        }
        // A migrated model is a current one (and is written as such).
        m.schema_version = SCHEMA_VERSION;
        if let Some(c) = &m.calibration {
            if c.scale.is_empty() || c.scale.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(ModelFileError::Parse {
                    path: path.to_owned(),
                    message: "calibration.scale must be positive finite numbers".into(),
                });
            }
        }
        if m.learn.learner == crate::predict::model::Learner::Robust {
            m.learn
                .robust
                .check()
                .map_err(|why| ModelFileError::Parse {
                    path: path.to_owned(),
                    message: format!("learn.robust: {why}"),
                })?;
        }
        if let Some(st) = &m.robust_state {
            let j = m.gmr.dim();
            if !(st.n_eff.is_finite() && st.n_eff >= 0.0) {
                return Err(ModelFileError::Parse {
                    path: path.to_owned(),
                    message: format!("robust_state.n_eff = {} is not a finite count", st.n_eff),
                });
            }
            if let Some(i) = st
                .buffer
                .iter()
                .position(|z| z.len() != j || z.iter().any(|v| !v.is_finite()))
            {
                return Err(ModelFileError::Parse {
                    path: path.to_owned(),
                    message: format!(
                        "robust_state.buffer[{i}] is not {j} finite values (2d for d = {})",
                        m.gmr.d
                    ),
                });
            }
        }
        // The participant names output directories (`simulate`, `plan`).
        if let Err(why) = super::untrusted::check_id(&m.participant) {
            return Err(ModelFileError::Parse {
                path: path.to_owned(),
                message: format!("participant id {why}"),
            });
        }
        // The untrained snapshot (`model_trial_00.json`: no trial seen,
        // k = 0) holds no GMR units; every other model must.
        let untrained = m.k == 0 && m.trials_seen.is_empty() && m.gmr.components.is_empty();
        if untrained {
            m.gmr.validate_order()
        } else {
            m.gmr.validate()
        }
        .map_err(|source| ModelFileError::Model {
            path: path.to_owned(),
            source,
        })?;
        for (i, w) in m.working_positions.iter().enumerate() {
            if !(w.pi.is_finite() && w.pi >= 0.0)
                || w.mean.iter().chain(&w.cov).any(|v| !v.is_finite())
            {
                return Err(ModelFileError::Parse {
                    path: path.to_owned(),
                    message: format!(
                        "working_positions[{i}] ({:?}) has a weight, mean or covariance that is not finite",
                        w.name
                    ),
                });
            }
        }
        Ok(m)
    }

    /// Reads a model file.
    pub fn read(path: &Path) -> Result<Self, ModelFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelFileError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Writes atomically; refuses to replace an existing file unless `force`.
    pub fn write(&self, path: &Path, force: bool) -> Result<(), ModelFileError> {
        if path.exists() && !force {
            return Err(ModelFileError::Exists {
                path: path.to_owned(),
            });
        }
        // Serialising plain data cannot fail.
        let text = serde_json::to_string_pretty(self).unwrap_or_default();
        atomic::write_file(path, text.as_bytes()).map_err(|source| ModelFileError::Io {
            path: path.to_owned(),
            source,
        })
    }
}
