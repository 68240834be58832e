//! Worker motion prediction (pure): the working-position model of Sec. III-A.
//! The autoregressive GMR, its rollout and online EM (Sec. III-B/C) follow.

pub mod working;

pub use working::{WorkingError, WorkingPositionModel};
