//! coworker's integration tests, one test binary (one link of the crate and
//! its dependencies instead of one per file; the tests of every module run
//! in parallel). Each module is one area: the CLI at the process boundary,
//! goldens of the versioned files, recordings, learning, planning, the
//! closed loop, independent-tool references.

mod audit;
mod citr;
mod cli;
mod common;
mod degenerate;
mod formats;
mod fuzz_regressions;
mod gmr_reference;
mod golden;
mod interop;
mod learn;
mod learning_trials;
mod plan;
mod planner_reference;
mod predictor;
mod recordings;
mod scale;
mod simulate;
mod trackers;
mod untrusted;
