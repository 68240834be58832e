//! Progress bars on a terminal, silence when piped.

use coworker::Observe;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

/// An indicatif bar that draws only when stderr is a terminal.
pub struct Bar(ProgressBar);

impl Bar {
    /// A bar of `total` units labelled `what`.
    pub fn new(total: u64, what: &str) -> Self {
        Self::shown_if(true, total, what)
    }

    /// A bar that draws only when `show` and stderr is a terminal (a stage
    /// inside `run` leaves the terminal to `run`'s own bar).
    pub fn shown_if(show: bool, total: u64, what: &str) -> Self {
        let pb = ProgressBar::with_draw_target(
            Some(total),
            if show && std::io::stderr().is_terminal() {
                ProgressDrawTarget::stderr()
            } else {
                ProgressDrawTarget::hidden()
            },
        );
        if let Ok(style) =
            ProgressStyle::with_template("{prefix:>10} [{bar:30}] {pos}/{len} {msg} ({eta})")
        {
            pb.set_style(style.progress_chars("=> "));
        }
        pb.set_prefix(what.to_string());
        Self(pb)
    }
    /// One more unit done.
    pub fn inc(&self) {
        self.0.inc(1);
    }
    /// Clears the bar.
    pub fn finish(&self) {
        self.0.finish_and_clear();
    }
}

impl Observe for Bar {
    fn progress(&self, done: u64, _total: u64, what: &str) {
        self.0.set_position(done);
        self.0.set_message(what.to_string());
    }
}
