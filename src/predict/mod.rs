//! Worker motion prediction (pure): the working-position model of Sec. III-A,
//! the autoregressive GMR with its rollout and online EM (Sec. III-B/C), and
//! the learned predictor with its causal evaluation.

pub mod arrival;
pub mod baselines;
pub mod gmr;
pub mod model;
pub mod online;
pub mod robust;
pub mod tape;
pub mod working;

pub use gmr::{Compiled, Gmr, RolloutMode, Step};
pub use model::{evaluate, Accuracy, LearnSettings, Predictor};
pub use working::{WorkingError, WorkingPositionModel};
