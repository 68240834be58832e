//! Worker motion prediction (pure): the working-position model of Sec. III-A
//! and the autoregressive GMR with its rollout and online EM (Sec. III-B/C).

pub mod gmr;
pub mod working;

pub use gmr::{Compiled, Gmr, RolloutMode, Step};
pub use working::{WorkingError, WorkingPositionModel};
