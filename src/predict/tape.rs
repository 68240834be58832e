//! Forecasts recorded once and replayed.
//!
//! In the closed loop the worker's forecast at a sensor step depends only on
//! the worker track (the forecaster sees the observed history, never the
//! robot), so every simulation of one trial with one model asks its
//! forecaster the same questions in the same order, whatever the avoidance
//! mode, w or planner options. [`Recorder`] keeps the answers of one run as a
//! [`Tape`]; [`Replayer`] gives them back to the next run without rolling the
//! mixture out again.
//!
//! Replay is exact, not approximate: each call's history is compared with
//! the recorded one bit for bit, and at the first call that differs (another
//! track, a history the recording never saw) the replayer hands over to the
//! real forecaster, first feeding it every call replayed so far so that a
//! stateful forecaster ([`super::model::Adaptive`]) is in the state it would
//! have reached. The answers are then those of the forecaster alone, whatever
//! tape it was given.

use super::gmr::Step;
use super::model::Forecaster;
use nalgebra::Vector2;

/// The calls of one run, in order, in flat buffers (recording a call
/// appends to them; nothing is allocated per call once they have grown).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tape {
    /// Every call's history, one after another.
    recent: Vec<Vector2<f64>>,
    /// Every call's answer, one after another.
    out: Vec<Step>,
    /// Per call: where its history and its answer end in the buffers.
    ends: Vec<(usize, usize)>,
    /// Per call: the forecaster's inflation after it.
    inflation: Vec<f64>,
}

impl Tape {
    /// Calls recorded.
    pub fn len(&self) -> usize {
        self.ends.len()
    }

    /// True when nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.ends.is_empty()
    }

    /// Approximate memory held, bytes.
    pub fn bytes(&self) -> usize {
        self.recent.len() * std::mem::size_of::<Vector2<f64>>()
            + self.out.len() * std::mem::size_of::<Step>()
            + self.ends.len() * (std::mem::size_of::<(usize, usize)>() + std::mem::size_of::<f64>())
    }

    /// Call `i`: (history, answer).
    fn call(&self, i: usize) -> (&[Vector2<f64>], &[Step]) {
        let (r0, o0) = i.checked_sub(1).map_or((0, 0), |j| self.ends[j]);
        let (r1, o1) = self.ends[i];
        (&self.recent[r0..r1], &self.out[o0..o1])
    }

    fn push(&mut self, recent: &[Vector2<f64>], out: &[Step], inflation: f64) {
        self.recent.extend_from_slice(recent);
        self.out.extend_from_slice(out);
        self.ends.push((self.recent.len(), self.out.len()));
        self.inflation.push(inflation);
    }
}

/// A forecaster that answers through `inner` and records every call.
pub struct Recorder<'a> {
    inner: &'a mut dyn Forecaster,
    tape: Tape,
}

impl<'a> Recorder<'a> {
    /// Records the calls answered by `inner`.
    pub fn new(inner: &'a mut dyn Forecaster) -> Self {
        Self {
            inner,
            tape: Tape::default(),
        }
    }

    /// The calls recorded so far.
    pub fn into_tape(self) -> Tape {
        self.tape
    }
}

impl Forecaster for Recorder<'_> {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        self.inner.forecast(recent, out);
        self.tape.push(recent, out, self.inner.inflation());
    }
    fn history_len(&self) -> usize {
        self.inner.history_len()
    }
    fn inflation(&self) -> f64 {
        self.inner.inflation()
    }
    fn regions(&self) -> Option<&[[f64; 3]]> {
        self.inner.regions()
    }
}

/// A forecaster that answers from a [`Tape`] while the calls match it, and
/// through `inner` (a fresh forecaster of the same kind as the recorded one)
/// from the first call that does not.
pub struct Replayer<'a> {
    inner: &'a mut dyn Forecaster,
    tape: &'a Tape,
    /// Calls answered from the tape.
    pos: usize,
    /// Handed over to `inner`.
    live: bool,
}

impl<'a> Replayer<'a> {
    /// Replays `tape`; `inner` must be the forecaster the tape was recorded
    /// with, in its initial state.
    pub fn new(inner: &'a mut dyn Forecaster, tape: &'a Tape) -> Self {
        Self {
            inner,
            tape,
            pos: 0,
            live: false,
        }
    }

    /// Calls answered from the tape (all of them when it never diverged).
    pub fn replayed(&self) -> usize {
        self.pos
    }

    /// True once a call differed from the tape and `inner` took over.
    pub fn diverged(&self) -> bool {
        self.live
    }

    fn hand_over(&mut self) {
        let mut scratch = Vec::new();
        for i in 0..self.pos {
            let (recent, out) = self.tape.call(i);
            scratch.clear();
            scratch.resize(out.len(), Step::default());
            self.inner.forecast(recent, &mut scratch);
        }
        self.live = true;
    }
}

impl Forecaster for Replayer<'_> {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        if !self.live {
            if self.pos < self.tape.len() {
                let (r, o) = self.tape.call(self.pos);
                if r == recent && o.len() == out.len() {
                    out.copy_from_slice(o);
                    self.pos += 1;
                    return;
                }
            }
            self.hand_over();
        }
        self.inner.forecast(recent, out);
    }
    fn history_len(&self) -> usize {
        self.inner.history_len()
    }
    fn inflation(&self) -> f64 {
        match self.pos.checked_sub(1) {
            Some(last) if !self.live => self.tape.inflation[last],
            _ => self.inner.inflation(),
        }
    }
    fn regions(&self) -> Option<&[[f64; 3]]> {
        self.inner.regions()
    }
}

/// Serves each call of a *stateless* forecaster (its answer depends on the
/// call alone, as the compiled GMR's does) from a tape of the same
/// forecaster's calls with full-length outputs: the next call on the tape,
/// within a few, with the same history and at least as many steps gives its
/// first steps (a rollout's steps do not depend on how many follow). Any
/// other call is answered by `inner`. So the answers are always `inner`'s.
pub struct PrefixReplayer<'a> {
    inner: &'a mut dyn Forecaster,
    tape: &'a Tape,
    pos: usize,
    served: usize,
}

/// How many tape calls [`PrefixReplayer`] looks past for a match (a causal
/// evaluation skips each segment's last anchor, which has no later sample).
const PREFIX_LOOKAHEAD: usize = 4;

impl<'a> PrefixReplayer<'a> {
    /// Replays `tape` for `inner`, which must be stateless.
    pub fn new(inner: &'a mut dyn Forecaster, tape: &'a Tape) -> Self {
        Self {
            inner,
            tape,
            pos: 0,
            served: 0,
        }
    }

    /// Calls answered from the tape.
    pub fn served(&self) -> usize {
        self.served
    }
}

impl Forecaster for PrefixReplayer<'_> {
    fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
        let end = (self.pos + PREFIX_LOOKAHEAD).min(self.tape.len());
        for i in self.pos..end {
            let (r, o) = self.tape.call(i);
            if r == recent && o.len() >= out.len() {
                out.copy_from_slice(&o[..out.len()]);
                self.pos = i + 1;
                self.served += 1;
                return;
            }
        }
        self.inner.forecast(recent, out);
    }
    fn history_len(&self) -> usize {
        self.inner.history_len()
    }
    fn inflation(&self) -> f64 {
        self.inner.inflation()
    }
    fn regions(&self) -> Option<&[[f64; 3]]> {
        self.inner.regions()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix2;
    use proptest::prelude::*;

    /// A stateful forecaster: its answer depends on the history and on every
    /// call before (as an adaptive inflation does).
    #[derive(Default)]
    struct Stateful {
        state: f64,
    }

    impl Forecaster for Stateful {
        fn forecast(&mut self, recent: &[Vector2<f64>], out: &mut [Step]) {
            self.state = 0.5 * self.state + recent[0].x - 0.25 * recent[1].y;
            for (k, s) in out.iter_mut().enumerate() {
                s.mean = recent[0] + Vector2::new(self.state, k as f64);
                s.cov = Matrix2::identity() * (1.0 + self.state.abs());
            }
        }
        fn history_len(&self) -> usize {
            2
        }
        fn inflation(&self) -> f64 {
            1.0 + self.state.abs()
        }
    }

    /// Every call's answer and inflation, from `f`.
    fn answers(f: &mut dyn Forecaster, calls: &[[f64; 4]], n: usize) -> Vec<(Vec<Step>, f64)> {
        calls
            .iter()
            .map(|c| {
                let recent = [Vector2::new(c[0], c[1]), Vector2::new(c[2], c[3])];
                let mut out = vec![Step::default(); n];
                f.forecast(&recent, &mut out);
                (out, f.inflation())
            })
            .collect()
    }

    fn calls() -> impl Strategy<Value = Vec<[f64; 4]>> {
        prop::collection::vec(prop::array::uniform4(-2.0f64..2.0), 1..30)
    }

    proptest! {
        /// Replaying the recorded calls gives the forecaster's own answers,
        /// all from the tape.
        #[test]
        fn replay_of_the_same_calls_is_the_forecasters(c in calls()) {
            let want = answers(&mut Stateful::default(), &c, 5);
            let mut inner = Stateful::default();
            let mut rec = Recorder::new(&mut inner);
            prop_assert_eq!(&answers(&mut rec, &c, 5), &want);
            let tape = rec.into_tape();
            prop_assert_eq!(tape.len(), c.len());
            let mut fresh = Stateful::default();
            let mut rp = Replayer::new(&mut fresh, &tape);
            prop_assert_eq!(&answers(&mut rp, &c, 5), &want);
            prop_assert_eq!(rp.replayed(), c.len());
            prop_assert!(!rp.diverged());
            // The inner forecaster was never asked.
            prop_assert_eq!(fresh.state, 0.0);
        }

        /// Calls that leave the tape at any point get what the forecaster
        /// alone gives for them, state included.
        #[test]
        fn replay_that_diverges_hands_over_exactly(
            c in calls(), other in calls(), cut in 0usize..30,
        ) {
            let cut = cut.min(c.len());
            let mut inner = Stateful::default();
            let mut rec = Recorder::new(&mut inner);
            answers(&mut rec, &c, 5);
            let tape = rec.into_tape();
            // The same calls up to `cut`, then others (shifted so they differ).
            let mut asked: Vec<[f64; 4]> = c[..cut].to_vec();
            asked.extend(other.iter().map(|o| [o[0] + 10.0, o[1], o[2], o[3]]));
            let want = answers(&mut Stateful::default(), &asked, 5);
            let mut fresh = Stateful::default();
            let mut rp = Replayer::new(&mut fresh, &tape);
            prop_assert_eq!(&answers(&mut rp, &asked, 5), &want);
            prop_assert_eq!(rp.replayed(), cut);
            prop_assert!(rp.diverged());
        }
    }

    #[test]
    fn a_different_horizon_is_not_replayed() {
        let c = [[0.1, 0.2, 0.3, 0.4], [0.5, 0.6, 0.7, 0.8]];
        let mut inner = Stateful::default();
        let mut rec = Recorder::new(&mut inner);
        answers(&mut rec, &c, 5);
        let tape = rec.into_tape();
        assert!(tape.bytes() >= 2 * 5 * std::mem::size_of::<Step>());
        let mut fresh = Stateful::default();
        let mut rp = Replayer::new(&mut fresh, &tape);
        assert_eq!(
            answers(&mut rp, &c, 7),
            answers(&mut Stateful::default(), &c, 7)
        );
        assert_eq!(rp.replayed(), 0);
    }
}
