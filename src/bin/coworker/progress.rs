//! Progress bars on a terminal, silence when piped.

use coworker::Observe;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

/// An indicatif bar that draws only when stderr is a terminal; its length
/// follows the totals the library reports.
pub struct Bar(ProgressBar);

impl Bar {
    /// A bar labelled `what`.
    pub fn new(what: &str) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let pb = ProgressBar::with_draw_target(
            Some(0),
            if terminal {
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
}

impl Observe for Bar {
    fn progress(&self, done: u64, total: u64, what: &str) {
        self.0.set_length(total);
        self.0.set_position(done);
        self.0.set_message(what.to_string());
    }

    fn finish(&self) {
        self.0.finish_and_clear();
    }

    /// A stage of `run` on a terminal: a line above the bar.
    fn stage(&self, what: &str) {
        if std::io::stderr().is_terminal() {
            self.0.println(format!("== {what}"));
        }
    }
}
