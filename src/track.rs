//! Worker tracks: raw samples as recorded, data-quality findings, and
//! resampling onto the cell's sensor grid (pure; no I/O).
//!
//! # Handling (documented in docs/formats.md, "Data quality")
//!
//! [`clean`] walks the raw samples in recorded order and
//! - drops samples with a NaN or infinite coordinate or time (warning);
//! - drops samples whose stamp equals the previous kept stamp (duplicate, warning);
//! - drops samples whose stamp is earlier than the previous kept stamp
//!   (non-monotonic, warning) - the recording order is kept, never re-sorted;
//! - drops isolated spikes (warning): a sample that is more than
//!   [`SPIKE_SPEED_M_S`] away, as a speed, from both its kept neighbours
//!   while they are consistent with each other (a tracker glitch or a flipped
//!   bit in a coordinate; at the ends, a sample inconsistent with the next two);
//! - marks every interval between kept samples longer than `max_gap_periods`
//!   times the median source period, or than [`MAX_INTERVAL_S`], as a
//!   tracking loss (warning).
//!
//! [`resample`] then interpolates linearly onto a uniform grid of period `dt_s`
//! anchored at the first kept sample, independently inside each run of samples
//! without tracking loss; grid points inside a tracking loss get no value, so a
//! track becomes a list of [`Segment`]s. Sources faster than `dt_s` (e.g. 100 Hz)
//! are linearly interpolated at the grid times, slower ones (a 2.5 Hz tracker)
//! are linearly upsampled: the grid carries no information the source did not.

use serde::Serialize;

/// One raw position sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sample {
    /// Time, s (recording clock).
    pub t_s: f64,
    /// x in the cell frame, m.
    pub x: f64,
    /// y in the cell frame, m.
    pub y: f64,
}

/// The kind of a data-quality finding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum IssueKind {
    /// A coordinate or the stamp is NaN or infinite; the sample was dropped.
    NonFinite,
    /// The stamp equals the previous one; the sample was dropped.
    DuplicateStamp,
    /// The stamp goes backwards; the sample was dropped.
    NonMonotonic,
    /// An isolated jump no person can make; the sample was dropped.
    Spike,
    /// No sample for longer than the gap threshold; marked as tracking loss.
    Gap,
    /// The recording ended mid-record; complete messages before the cut were kept.
    Truncated,
    /// Fewer samples than the computation needs.
    TooShort,
    /// The source rate differs from the cell's; the track was resampled.
    Resampled,
    /// Which person of a multi-person recording is the worker (a note).
    Person,
}

/// One data-quality finding.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Issue {
    /// What was found.
    pub kind: IssueKind,
    /// Number of samples (or intervals) affected.
    pub count: usize,
    /// Time of the first occurrence, s, when known.
    pub first_t_s: Option<f64>,
    /// Human-readable description including how it was handled.
    pub message: String,
}

impl Issue {
    /// Whether the finding changes what downstream computations see.
    pub fn is_warning(&self) -> bool {
        !matches!(self.kind, IssueKind::Resampled | IssueKind::Person)
    }
}

/// An interval without tracking.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Gap {
    /// Last sample before the gap, s.
    pub from_s: f64,
    /// First sample after the gap, s.
    pub to_s: f64,
}

/// Result of [`clean`]: the kept samples and what was found.
#[derive(Debug, Clone, PartialEq)]
pub struct Cleaned {
    /// Finite samples with strictly increasing stamps.
    pub samples: Vec<Sample>,
    /// Tracking losses between kept samples.
    pub gaps: Vec<Gap>,
    /// Median source period, s (None with fewer than two kept samples).
    pub median_period_s: Option<f64>,
    /// Findings, one per kind.
    pub issues: Vec<Issue>,
}

#[derive(Default)]
struct Tally {
    count: usize,
    first: Option<f64>,
}

impl Tally {
    fn hit(&mut self, t: f64) {
        self.count += 1;
        if self.first.is_none() && t.is_finite() {
            self.first = Some(t);
        }
    }
}

/// Median of a non-empty slice (selects in a copy: linear time, the same
/// value a sort gives).
fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    let n = s.len();
    let (lower, mid, _) = s.select_nth_unstable_by(n / 2, f64::total_cmp);
    let mid = *mid;
    if n % 2 == 1 {
        mid
    } else {
        // The largest of the lower half is the other middle value.
        let below = lower.iter().copied().max_by(f64::total_cmp).unwrap_or(mid);
        0.5 * (below + mid)
    }
}

/// The longest interval between samples that is still tracking, whatever
/// the source rate: a longer one is always a tracking loss (also bounds the
/// grid a track is resampled onto, e.g. after a corrupt stamp).
pub const MAX_INTERVAL_S: f64 = 10.0;

/// The speed no tracked person reaches (a sprinter peaks near 12 m/s):
/// an isolated sample that would need more to reach and leave is a glitch.
pub const SPIKE_SPEED_M_S: f64 = 15.0;

fn speed(a: &Sample, b: &Sample) -> f64 {
    // sqrt of the sum of squares, not hypot: positions are metres, far
    // from overflow, and hypot's care costs several times more.
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    (dx * dx + dy * dy).sqrt() / (b.t_s - a.t_s).abs().max(1e-9)
}

/// Indices of isolated spikes in finite, strictly increasing samples.
fn spikes(s: &[Sample]) -> Vec<usize> {
    let v = SPIKE_SPEED_M_S;
    let n = s.len();
    let mut out = Vec::new();
    if n < 3 {
        return out;
    }
    for i in 0..n {
        let spike = if i == 0 {
            speed(&s[0], &s[1]) > v && speed(&s[0], &s[2]) > v && speed(&s[1], &s[2]) <= v
        } else if i == n - 1 {
            speed(&s[n - 1], &s[n - 2]) > v
                && speed(&s[n - 1], &s[n - 3]) > v
                && speed(&s[n - 3], &s[n - 2]) <= v
        } else {
            speed(&s[i - 1], &s[i]) > v
                && speed(&s[i], &s[i + 1]) > v
                && speed(&s[i - 1], &s[i + 1]) <= v
        };
        if spike {
            out.push(i);
        }
    }
    out
}

/// Cleans raw samples as documented in the module header.
pub fn clean(raw: &[Sample], max_gap_periods: f64) -> Cleaned {
    clean_with_losses(raw, max_gap_periods, &[])
}

/// [`clean`], with the times (s, sorted) of messages that did not contain
/// the person: every interval between kept samples that holds one is a
/// tracking loss however short, so it is never interpolated across.
pub fn clean_with_losses(raw: &[Sample], max_gap_periods: f64, losses: &[f64]) -> Cleaned {
    let (mut nonfinite, mut dup, mut back) = (Tally::default(), Tally::default(), Tally::default());
    let mut samples: Vec<Sample> = Vec::with_capacity(raw.len());
    for s in raw {
        if !(s.t_s.is_finite() && s.x.is_finite() && s.y.is_finite()) {
            nonfinite.hit(s.t_s);
            continue;
        }
        if let Some(last) = samples.last() {
            if s.t_s == last.t_s {
                dup.hit(s.t_s);
                continue;
            }
            if s.t_s < last.t_s {
                back.hit(s.t_s);
                continue;
            }
        }
        samples.push(*s);
    }
    let mut spike = Tally::default();
    let drop = spikes(&samples);
    if !drop.is_empty() {
        for &i in &drop {
            spike.hit(samples[i].t_s);
        }
        let mut i = 0;
        samples.retain(|_| {
            i += 1;
            drop.binary_search(&(i - 1)).is_err()
        });
    }
    let mut issues = Vec::new();
    let mut push = |kind, t: Tally, what: &str| {
        if t.count > 0 {
            issues.push(Issue {
                kind,
                count: t.count,
                first_t_s: t.first,
                message: format!("{} {what}", t.count),
            });
        }
    };
    push(
        IssueKind::NonFinite,
        nonfinite,
        "sample(s) with NaN/inf values dropped",
    );
    push(
        IssueKind::DuplicateStamp,
        dup,
        "sample(s) with a duplicate stamp dropped (first kept)",
    );
    push(
        IssueKind::NonMonotonic,
        back,
        "sample(s) with a stamp earlier than the previous one dropped",
    );
    push(
        IssueKind::Spike,
        spike,
        &format!("isolated spike(s) faster than {SPIKE_SPEED_M_S} m/s to reach and leave dropped"),
    );

    let periods: Vec<f64> = samples.windows(2).map(|w| w[1].t_s - w[0].t_s).collect();
    let median_period_s = (!periods.is_empty()).then(|| median(&periods));
    let mut gaps = Vec::new();
    if let Some(p) = median_period_s {
        let limit = (max_gap_periods * p).min(MAX_INTERVAL_S);
        let lost_between = |a: f64, b: f64| {
            let i = losses.partition_point(|&t| t <= a);
            losses.get(i).is_some_and(|&t| t < b)
        };
        for w in samples.windows(2) {
            if w[1].t_s - w[0].t_s > limit || lost_between(w[0].t_s, w[1].t_s) {
                gaps.push(Gap {
                    from_s: w[0].t_s,
                    to_s: w[1].t_s,
                });
            }
        }
        if !gaps.is_empty() {
            let longest = gaps.iter().map(|g| g.to_s - g.from_s).fold(0.0, f64::max);
            issues.push(Issue {
                kind: IssueKind::Gap,
                count: gaps.len(),
                first_t_s: Some(gaps[0].from_s),
                message: format!(
                    "{} gap(s) longer than {max_gap_periods} periods ({:.3} s) marked as tracking loss; longest {longest:.3} s",
                    gaps.len(),
                    limit
                ),
            });
        }
    }
    Cleaned {
        samples,
        gaps,
        median_period_s,
        issues,
    }
}

/// A run of uniformly spaced positions without tracking loss.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Segment {
    /// Time of the first point, s.
    pub t0_s: f64,
    /// Positions at t0_s + k dt_s, m.
    pub points: Vec<[f64; 2]>,
}

/// A track on the cell's sensor grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Resampled {
    /// Grid period, s.
    pub dt_s: f64,
    /// Runs without tracking loss, in time order; all on one grid.
    pub segments: Vec<Segment>,
}

impl Resampled {
    /// Total number of grid points with a value.
    pub fn len(&self) -> usize {
        self.segments.iter().map(|s| s.points.len()).sum()
    }
    /// Whether no grid point has a value.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Resamples cleaned samples onto a grid of period `dt_s` anchored at the first
/// sample, never interpolating across a gap.
pub fn resample(c: &Cleaned, dt_s: f64) -> Resampled {
    let mut segments = Vec::new();
    let Some(first) = c.samples.first() else {
        return Resampled { dt_s, segments };
    };
    let origin = first.t_s;
    // Split kept samples into runs at the gaps.
    let mut start = 0usize;
    let mut gap_iter = c.gaps.iter().peekable();
    let n = c.samples.len();
    let mut runs = Vec::new();
    for i in 1..n {
        if let Some(g) = gap_iter.peek() {
            if c.samples[i - 1].t_s == g.from_s && c.samples[i].t_s == g.to_s {
                runs.push(start..i);
                start = i;
                gap_iter.next();
            }
        }
    }
    runs.push(start..n);
    for run in runs {
        let s = &c.samples[run];
        let (t_a, t_b) = (s[0].t_s, s[s.len() - 1].t_s);
        // First grid index at or after t_a (with a tolerance for float round-off).
        let k0 = ((t_a - origin) / dt_s - 1e-9).ceil().max(0.0) as u64;
        let mut points = Vec::new();
        let mut j = 0usize;
        let mut k = k0;
        loop {
            let t = origin + k as f64 * dt_s;
            if t > t_b + 1e-9 * dt_s {
                break;
            }
            while j + 1 < s.len() && s[j + 1].t_s < t {
                j += 1;
            }
            let p = if j + 1 < s.len() {
                let (a, b) = (s[j], s[j + 1]);
                let u = ((t - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0);
                [a.x + u * (b.x - a.x), a.y + u * (b.y - a.y)]
            } else {
                [s[j].x, s[j].y]
            };
            points.push(p);
            k += 1;
        }
        if !points.is_empty() {
            segments.push(Segment {
                t0_s: origin + k0 as f64 * dt_s,
                points,
            });
        }
    }
    Resampled { dt_s, segments }
}

/// Cleans and resamples, adding a finding when the source rate is not the cell's.
pub fn prepare(raw: &[Sample], dt_s: f64, max_gap_periods: f64) -> (Resampled, Vec<Issue>) {
    prepare_with_losses(raw, &[], dt_s, max_gap_periods)
}

/// [`prepare`] with the times (s, sorted) of messages that lost the person
/// ([`clean_with_losses`]).
pub fn prepare_with_losses(
    raw: &[Sample],
    losses: &[f64],
    dt_s: f64,
    max_gap_periods: f64,
) -> (Resampled, Vec<Issue>) {
    let c = checked(raw, losses, dt_s, max_gap_periods);
    let r = resample(&c, dt_s);
    (r, c.issues)
}

/// The findings [`prepare`] reports, without building the resampled track
/// (what `inspect` needs).
pub fn quality(raw: &[Sample], dt_s: f64, max_gap_periods: f64) -> Vec<Issue> {
    checked(raw, &[], dt_s, max_gap_periods).issues
}

/// Cleaning and the checks on the cleaned samples.
fn checked(raw: &[Sample], losses: &[f64], dt_s: f64, max_gap_periods: f64) -> Cleaned {
    let mut c = clean_with_losses(raw, max_gap_periods, losses);
    if let Some(p) = c.median_period_s {
        if (p - dt_s).abs() > 0.02 * dt_s {
            c.issues.push(Issue {
                kind: IssueKind::Resampled,
                count: c.samples.len(),
                first_t_s: None,
                message: format!(
                    "source period {p:.4} s ({:.2} Hz) resampled to {dt_s} s by linear interpolation",
                    1.0 / p
                ),
            });
        }
    }
    if c.samples.len() < 2 {
        c.issues.push(Issue {
            kind: IssueKind::TooShort,
            count: c.samples.len(),
            first_t_s: c.samples.first().map(|s| s.t_s),
            message: format!("only {} usable sample(s)", c.samples.len()),
        });
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn s(t: f64, x: f64) -> Sample {
        Sample { t_s: t, x, y: -x }
    }

    #[test]
    fn clean_drops_and_reports_each_kind() {
        let raw = vec![
            s(0.0, 0.0),
            s(0.03, f64::NAN),
            s(0.03, 0.1),
            s(0.03, 0.2),
            s(0.02, 0.3),
            s(0.06, 0.4),
            s(1.0, 0.5),
            s(1.03, 0.6),
        ];
        let c = clean(&raw, 5.0);
        assert_eq!(c.samples.len(), 5);
        let kinds: Vec<_> = c.issues.iter().map(|i| (i.kind, i.count)).collect();
        assert_eq!(
            kinds,
            vec![
                (IssueKind::NonFinite, 1),
                (IssueKind::DuplicateStamp, 1),
                (IssueKind::NonMonotonic, 1),
                (IssueKind::Gap, 1)
            ]
        );
        assert_eq!(
            c.gaps,
            vec![Gap {
                from_s: 0.06,
                to_s: 1.0
            }]
        );
    }

    #[test]
    fn isolated_spikes_are_dropped_and_real_motion_kept() {
        // A walk at 1.5 m/s with a flipped-exponent glitch mid-track and a
        // 0.5 m tracker jump at the start.
        let mut raw: Vec<Sample> = (0..50)
            .map(|i| s(i as f64 * 0.03, i as f64 * 0.045))
            .collect();
        raw[20].x = 2.5e288;
        raw[0].y += 1.0;
        let c = clean(&raw, 5.0);
        assert_eq!(c.samples.len(), 48);
        assert!(c.samples.iter().all(|p| p.x.abs() < 3.0));
        let spike = c
            .issues
            .iter()
            .find(|i| i.kind == IssueKind::Spike)
            .expect("spike issue");
        assert_eq!((spike.count, spike.first_t_s), (2, Some(0.0)));
        // A sprint at 9 m/s and a step change (a real move, consistent after) stay.
        let mut fast: Vec<Sample> = (0..50)
            .map(|i| s(i as f64 * 0.03, i as f64 * 0.27))
            .collect();
        for p in fast.iter_mut().skip(25) {
            p.x += 1.0;
        }
        let c = clean(&fast, 5.0);
        assert_eq!(c.samples.len(), 50);
        assert!(c.issues.iter().all(|i| i.kind != IssueKind::Spike));
    }

    #[test]
    fn sparse_stamps_are_tracking_losses_not_a_huge_grid() {
        // Three samples a million seconds apart (a corrupt stamp field): the
        // median period is huge, but every interval is a loss, not 6.7e7
        // grid points.
        let raw = [s(0.0, 0.0), s(1e6, 0.1), s(2e6, 0.2)];
        let (r, issues) = prepare(&raw, 0.03, 5.0);
        assert!(r.len() <= 3, "{} grid points", r.len());
        assert!(issues
            .iter()
            .any(|i| i.kind == IssueKind::Gap && i.count == 2));
    }

    #[test]
    fn resample_splits_at_gaps_and_interpolates() {
        let raw: Vec<Sample> = (0..5)
            .map(|i| s(i as f64 * 0.1, i as f64))
            .chain((0..3).map(|i| s(2.0 + i as f64 * 0.1, 10.0 + i as f64)))
            .collect();
        let c = clean(&raw, 3.0);
        let r = resample(&c, 0.05);
        assert_eq!(r.segments.len(), 2);
        let a = &r.segments[0];
        assert_eq!(a.points.len(), 9); // 0.0 ..= 0.4 every 0.05
        assert!((a.points[1][0] - 0.5).abs() < 1e-12);
        let b = &r.segments[1];
        assert!((b.t0_s - 2.0).abs() < 1e-9);
        assert_eq!(b.points.len(), 5);
        assert!((b.points[3][0] - 11.5).abs() < 1e-9);
    }

    #[test]
    fn citr_rate_is_reported_as_resampled() {
        let raw: Vec<Sample> = (0..100)
            .map(|i| s(i as f64 / 29.97, i as f64 * 0.04))
            .collect();
        let (r, issues) = prepare(&raw, 0.03, 5.0);
        assert!(issues.iter().any(|i| i.kind == IssueKind::Resampled));
        assert_eq!(r.segments.len(), 1);
        // 99/29.97 s = 3.303 s -> 111 grid points at 0.03 s.
        assert_eq!(r.segments[0].points.len(), 111);
    }

    #[test]
    fn slow_and_fast_sources_are_resampled_without_false_gaps() {
        // A 2.5 Hz tracker: 0.4 s periods are its normal rate, not gaps.
        let slow: Vec<Sample> = (0..26).map(|i| s(i as f64 * 0.4, i as f64 * 0.4)).collect();
        let (r, issues) = prepare(&slow, 0.03, 5.0);
        assert!(
            issues.iter().all(|i| i.kind == IssueKind::Resampled),
            "{issues:?}"
        );
        assert_eq!(r.segments.len(), 1);
        assert_eq!(r.segments[0].points.len(), 334); // 10 s / 0.03 + 1
        assert!((r.segments[0].points[100][0] - 3.0).abs() < 1e-9);
        // A 100 Hz source is interpolated at the grid times.
        let fast: Vec<Sample> = (0..301)
            .map(|i| s(i as f64 * 0.01, (i as f64 * 0.01).powi(2)))
            .collect();
        let (r, _) = prepare(&fast, 0.03, 5.0);
        assert_eq!(r.segments[0].points.len(), 101);
        assert!((r.segments[0].points[50][0] - 2.25).abs() < 1e-9);
    }

    proptest! {
        #[test]
        fn resampling_a_line_is_exact(v in -3.0f64..3.0, x0 in -10.0f64..10.0, period in 0.01f64..0.5, n in 2usize..200) {
            let raw: Vec<Sample> = (0..n).map(|i| { let t = i as f64 * period; Sample { t_s: t, x: x0 + v * t, y: 2.0 } }).collect();
            let c = clean(&raw, 5.0);
            prop_assert!(c.issues.is_empty());
            let r = resample(&c, 0.03);
            prop_assert_eq!(r.segments.len(), 1);
            for (k, p) in r.segments[0].points.iter().enumerate() {
                let t = r.segments[0].t0_s + k as f64 * 0.03;
                prop_assert!((p[0] - (x0 + v * t)).abs() < 1e-9);
                prop_assert!(t <= raw[n-1].t_s + 1e-9);
            }
        }

        #[test]
        fn cleaned_stamps_strictly_increase(ts in proptest::collection::vec(-1.0f64..1.0, 0..100)) {
            let raw: Vec<Sample> = ts.iter().map(|&t| s(t, t)).collect();
            let c = clean(&raw, 5.0);
            for w in c.samples.windows(2) { prop_assert!(w[1].t_s > w[0].t_s); }
            let dropped: usize = c.issues.iter().filter(|i| i.kind != IssueKind::Gap).map(|i| i.count).sum();
            prop_assert_eq!(dropped + c.samples.len(), raw.len());
        }
    }
}
