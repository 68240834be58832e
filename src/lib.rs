//! # coworker
//!
//! Learned worker-motion models, uncertainty-aware robot trajectory plans,
//! closed-loop simulations and safety-review reports for human-robot
//! collaborative assembly cells, after Kanazawa, Kinugawa and Kosuge,
//! "Adaptive Motion Planning for a Collaborative Robot Based on Prediction
//! Uncertainty to Enhance Human Safety and Work Efficiency" (IEEE T-RO 2019).
//!
//! The crate is a library with pure math modules and all file I/O at the edge:
//!
//! - [`cell`]: the cell configuration (layout, arm, Table I/II parameters),
//!   unchecked [`cell::CellParams`] -> [`cell::CellParams::check`] -> [`cell::Cell`].
//! - [`track`]: worker tracks, data-quality findings and resampling to the cell's
//!   sensor period (pure).
//! - [`gauss`]: Gaussian primitives - Cholesky log-density, Mahalanobis
//!   distance, chi-square thresholds, log-sum-exp responsibilities (pure).
//! - [`predict`]: the working-position GMM with task estimation and online EM (pure).
//! - [`arm`]: the two-link planar arm - kinematics, Jacobians, M(theta), C(theta, dtheta),
//!   the state equation and its derivatives (pure).
//! - [`plan`]: the receding-horizon cost of eq. 26-31, its adjoint gradient,
//!   steepest descent (Alg. 3) and iLQR, the warm-started receding step (pure).
//! - [`sim`]: the closed loop - 1 kHz reference and servo, the arm's dynamics, the
//!   robot's delivery task, waiting time and separation metrics (pure).
//! - [`report`]: tables, charts (plotters: SVG and PNG), ROC AUC and separation intervals for the safety review (pure).
//! - [`synth`]: the scenario generator behind the shipped dataset (pure, seeded).
//! - [`pipeline`]: every command's work over checked parameters - the run
//!   orchestration, the stages and the report's assembly (reads and writes files).
//! - [`io`]: recordings in (MCAP, rosbag2, CSV), CDR codecs, the rosbag2 writer,
//!   the dataset manifest and atomic file writes.
//!
//! Progress of long work is reported through the [`Observe`] trait so the math
//! never touches a terminal.

pub mod arm;
pub mod audit;
pub mod cell;
pub mod gauss;
pub mod io;
pub mod pipeline;
pub mod plan;
pub mod predict;
pub mod report;
pub mod sim;
pub mod synth;
pub mod track;

/// `coworker <version>`, written into every file the tool writes.
pub const WRITTEN_BY: &str = concat!("coworker ", env!("CARGO_PKG_VERSION"));

/// Receives progress from long-running library calls (argmin's `Observe`).
pub trait Observe {
    /// `done` of `total` units finished; `what` names the unit just finished.
    fn progress(&self, done: u64, total: u64, what: &str);
    /// The work this observer was following is over (a bar clears).
    fn finish(&self) {}
    /// A long call moved on to its next stage, named `what`.
    fn stage(&self, _what: &str) {}
}

/// An observer that ignores everything (for tests and piped output).
#[derive(Debug, Default, Clone, Copy)]
pub struct Quiet;

impl Observe for Quiet {
    fn progress(&self, _done: u64, _total: u64, _what: &str) {}
}
