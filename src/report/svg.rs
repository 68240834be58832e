//! Minimal SVG charts (lines, markers, reference lines, legend, axes with
//! round ticks), pure string building: self-contained images for the
//! report's HTML page and for viewing on their own.

use super::escape_html;
use std::fmt::Write as _;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// A polyline through the points.
    Line,
    /// Markers only.
    Points,
    /// A polyline with markers.
    LinePoints,
}

/// One series.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub name: String,
    /// (x, y) points; non-finite points break a line and are not drawn.
    pub points: Vec<(f64, f64)>,
    /// Drawing style.
    pub style: Style,
}

/// A reference line.
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// y = value, dashed, labelled.
    Horizontal(f64, String),
    /// y = x, dashed.
    Diagonal,
}

/// A chart.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Chart {
    /// Title.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// Series.
    pub series: Vec<Series>,
    /// Reference lines.
    pub references: Vec<Reference>,
    /// Force the y range to include 0.
    pub y_from_zero: bool,
}

const PALETTE: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];
const W: f64 = 640.0;
const H: f64 = 400.0;
const LEFT: f64 = 70.0;
const RIGHT: f64 = 160.0;
const TOP: f64 = 40.0;
const BOTTOM: f64 = 55.0;

/// Round tick positions covering [lo, hi] (about `n` of them).
pub fn ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() * step;
    let mut out = Vec::new();
    let mut v = first;
    while v <= hi + step * 1e-9 {
        out.push(if v.abs() < step * 1e-9 { 0.0 } else { v });
        v += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

impl Chart {
    /// The data range (x0, x1, y0, y1) with a margin; None if nothing is finite.
    fn range(&self) -> Option<(f64, f64, f64, f64)> {
        let pts = self
            .series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !x0.is_finite() {
            return None;
        }
        for r in &self.references {
            match r {
                Reference::Horizontal(v, _) => {
                    y0 = y0.min(*v);
                    y1 = y1.max(*v);
                }
                Reference::Diagonal => {
                    let (lo, hi) = (x0.min(y0), x1.max(y1));
                    (x0, x1, y0, y1) = (lo, hi, lo, hi);
                }
            }
        }
        if self.y_from_zero {
            y0 = y0.min(0.0);
            y1 = y1.max(0.0);
        }
        let pad = |a: f64, b: f64| {
            if b - a < 1e-12 {
                let d = a.abs().max(1.0) * 0.05;
                (a - d, b + d)
            } else {
                let d = (b - a) * 0.05;
                (a - d, b + d)
            }
        };
        let (x0, x1) = pad(x0, x1);
        let (y0, y1) = pad(y0, y1);
        Some((
            x0,
            x1,
            if self.y_from_zero {
                y0.max(0.0).min(y0 + (y1 - y0) * 0.05)
            } else {
                y0
            },
            y1,
        ))
    }

    /// The chart as a standalone SVG document.
    pub fn svg(&self) -> String {
        let mut o = String::new();
        let _ = writeln!(
            o,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="12">"#
        );
        let _ = writeln!(o, r##"<rect width="{W}" height="{H}" fill="#ffffff"/>"##);
        let _ = writeln!(
            o,
            r#"<text x="{}" y="22" font-size="15" text-anchor="middle">{}</text>"#,
            (LEFT + W - RIGHT) / 2.0,
            escape_html(&self.title)
        );
        let Some((x0, x1, y0, y1)) = self.range() else {
            let _ = writeln!(
                o,
                r#"<text x="{}" y="{}" text-anchor="middle">no data</text></svg>"#,
                W / 2.0,
                H / 2.0
            );
            return o;
        };
        let (pw, ph) = (W - LEFT - RIGHT, H - TOP - BOTTOM);
        let sx = |x: f64| LEFT + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| TOP + ph - (y - y0) / (y1 - y0) * ph;
        // Grid and ticks.
        for t in ticks(x0, x1, 6) {
            let x = sx(t);
            let _ = writeln!(
                o,
                r##"<line x1="{x:.1}" y1="{TOP}" x2="{x:.1}" y2="{:.1}" stroke="#e0e0e0"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                TOP + ph,
                TOP + ph + 16.0,
                fmt_tick(t)
            );
        }
        for t in ticks(y0, y1, 5) {
            let y = sy(t);
            let _ = writeln!(
                o,
                r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e0e0e0"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
                LEFT + pw,
                LEFT - 6.0,
                y + 4.0,
                fmt_tick(t)
            );
        }
        let _ = writeln!(
            o,
            r##"<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="#333333"/>"##
        );
        let _ = writeln!(
            o,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            LEFT + pw / 2.0,
            H - 12.0,
            escape_html(&self.x_label)
        );
        let _ = writeln!(
            o,
            r#"<text x="16" y="{:.1}" text-anchor="middle" transform="rotate(-90 16 {:.1})">{}</text>"#,
            TOP + ph / 2.0,
            TOP + ph / 2.0,
            escape_html(&self.y_label)
        );
        // References.
        for r in &self.references {
            match r {
                Reference::Horizontal(v, label) => {
                    let y = sy(*v);
                    let _ = writeln!(
                        o,
                        r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#555555" stroke-dasharray="6 4"/><text x="{:.1}" y="{:.1}" fill="#555555">{}</text>"##,
                        LEFT + pw,
                        LEFT + 4.0,
                        y - 4.0,
                        escape_html(label)
                    );
                }
                Reference::Diagonal => {
                    let (lo, hi) = (x0.max(y0), x1.min(y1));
                    let _ = writeln!(
                        o,
                        r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#555555" stroke-dasharray="6 4"/>"##,
                        sx(lo),
                        sy(lo),
                        sx(hi),
                        sy(hi)
                    );
                }
            }
        }
        // Series.
        for (i, s) in self.series.iter().enumerate() {
            let c = PALETTE[i % PALETTE.len()];
            if matches!(s.style, Style::Line | Style::LinePoints) {
                let mut run: Vec<String> = Vec::new();
                let flush = |run: &mut Vec<String>, o: &mut String| {
                    if run.len() > 1 {
                        let _ = writeln!(
                            o,
                            r#"<polyline fill="none" stroke="{c}" stroke-width="1.8" points="{}"/>"#,
                            run.join(" ")
                        );
                    }
                    run.clear();
                };
                for &(x, y) in &s.points {
                    if x.is_finite() && y.is_finite() {
                        run.push(format!("{:.1},{:.1}", sx(x), sy(y)));
                    } else {
                        flush(&mut run, &mut o);
                    }
                }
                flush(&mut run, &mut o);
            }
            if matches!(s.style, Style::Points | Style::LinePoints) {
                for &(x, y) in s
                    .points
                    .iter()
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                {
                    let _ = writeln!(
                        o,
                        r#"<circle cx="{:.1}" cy="{:.1}" r="3.2" fill="{c}"/>"#,
                        sx(x),
                        sy(y)
                    );
                }
            }
            let ly = TOP + 10.0 + 18.0 * i as f64;
            let lx = W - RIGHT + 12.0;
            let _ = writeln!(
                o,
                r#"<rect x="{lx}" y="{:.1}" width="14" height="4" fill="{c}"/><text x="{:.1}" y="{:.1}">{}</text>"#,
                ly - 2.0,
                lx + 20.0,
                ly + 4.0,
                escape_html(&s.name)
            );
        }
        o.push_str("</svg>\n");
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        let t = ticks(0.0, 1.0, 5);
        assert_eq!(t.len(), 6);
        assert!(t
            .iter()
            .zip([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
            .all(|(a, b)| (a - b).abs() < 1e-12));
        let t = ticks(-3.0, 17.0, 4);
        assert_eq!(t, vec![0.0, 5.0, 10.0, 15.0]);
        assert!(t.iter().all(|v| (-3.0..=17.0).contains(v)));
    }

    #[test]
    fn svg_has_a_polyline_per_series_and_breaks_at_gaps() {
        let c = Chart {
            title: "a < b".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![
                Series {
                    name: "one".into(),
                    points: vec![
                        (0.0, 0.0),
                        (1.0, 1.0),
                        (2.0, f64::NAN),
                        (3.0, 2.0),
                        (4.0, 3.0),
                    ],
                    style: Style::Line,
                },
                Series {
                    name: "two".into(),
                    points: vec![(0.0, 1.0), (4.0, 0.5)],
                    style: Style::Points,
                },
            ],
            references: vec![Reference::Horizontal(0.3, "0.3 m".into())],
            y_from_zero: true,
        };
        let s = c.svg();
        assert_eq!(s.matches("<polyline").count(), 2, "the NaN breaks the line");
        assert_eq!(s.matches("<circle").count(), 2);
        assert!(s.contains("a &lt; b"));
        assert!(s.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\""));
        assert!(s.trim_end().ends_with("</svg>"));
        let empty = Chart::default().svg();
        assert!(empty.contains("no data") && empty.trim_end().ends_with("</svg>"));
    }
}
