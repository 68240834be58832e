//! Report charts: a small data model (series, reference lines, labels)
//! rendered by plotters to SVG (text as SVG text) and to PNG (text drawn
//! with the bundled DejaVu Sans through ab_glyph, so no system font is
//! needed). Pure: returns bytes and strings; the caller writes files.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::sync::OnceLock;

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
    /// y = value, labelled.
    Horizontal(f64, String),
    /// y = x.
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
    /// The x quantity is a count (a trial number): ticks on integers only.
    pub x_integer: bool,
}

/// Why a chart could not be drawn.
#[derive(Debug, thiserror::Error)]
#[error("drawing the chart {title:?}: {message}")]
pub struct ChartError {
    /// The chart's title.
    pub title: String,
    /// What plotters said.
    pub message: String,
}

/// Width and height, pixels.
pub const SIZE: (u32, u32) = (720, 420);

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Registers the bundled font once (plotters' ab_glyph text needs it for
/// layout in both backends).
fn font_ready() -> bool {
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()
    })
}

impl Chart {
    /// The data range (x0, x1, y0, y1) with a margin; None if nothing is finite.
    pub fn range(&self) -> Option<(f64, f64, f64, f64)> {
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, y) in self
            .series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite())
        {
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
                Reference::Horizontal(v, _) if v.is_finite() => {
                    y0 = y0.min(*v);
                    y1 = y1.max(*v);
                }
                Reference::Horizontal(..) => {}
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
            let d = if b - a < 1e-12 {
                a.abs().max(1.0) * 0.05
            } else {
                (b - a) * 0.05
            };
            (a - d, b + d)
        };
        let (x0, x1) = pad(x0, x1);
        let (mut y0, y1) = pad(y0, y1);
        if self.y_from_zero
            && y0 < 0.0
            && self
                .series
                .iter()
                .flat_map(|s| &s.points)
                .all(|p| p.1.is_nan() || p.1 >= 0.0)
        {
            y0 = 0.0;
        }
        Some((x0, x1, y0, y1))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
        root.fill(&WHITE).map_err(e)?;
        let Some((x0, x1, y0, y1)) = self.range() else {
            root.draw(&Text::new(
                format!("{}: no data", self.title),
                (20, 20),
                ("sans-serif", 16).into_font(),
            ))
            .map_err(e)?;
            return root.present().map_err(e);
        };
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(62)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(e)?;
        let integer_x = |x: &f64| {
            if (x - x.round()).abs() < 1e-9 {
                format!("{:.0}", x.round())
            } else {
                String::new()
            }
        };
        let whole = ((x1.floor() - x0.ceil()) as usize + 1).clamp(2, 21);
        let mut mesh = chart.configure_mesh();
        if self.x_integer {
            mesh.x_labels(whole).x_label_formatter(&integer_x);
        }
        mesh.x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .light_line_style(WHITE.mix(0.0))
            .bold_line_style(RGBColor(225, 225, 225))
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(e)?;
        let grey = RGBColor(90, 90, 90);
        for r in &self.references {
            match r {
                Reference::Horizontal(v, label) if v.is_finite() => {
                    chart
                        .draw_series(DashedLineSeries::new(
                            [(x0, *v), (x1, *v)],
                            6,
                            4,
                            grey.stroke_width(1),
                        ))
                        .map_err(e)?;
                    chart
                        .draw_series(std::iter::once(Text::new(
                            label.clone(),
                            (x0 + (x1 - x0) * 0.01, *v),
                            ("sans-serif", 11).into_font().color(&grey),
                        )))
                        .map_err(e)?;
                }
                Reference::Horizontal(..) => {}
                Reference::Diagonal => {
                    let (lo, hi) = (x0.max(y0), x1.min(y1));
                    chart
                        .draw_series(DashedLineSeries::new(
                            [(lo, lo), (hi, hi)],
                            6,
                            4,
                            grey.stroke_width(1),
                        ))
                        .map_err(e)?;
                }
            }
        }
        for (i, s) in self.series.iter().enumerate() {
            let c = PALETTE[i % PALETTE.len()];
            let mut labelled = false;
            let label = |a: &mut plotters::chart::SeriesAnno<'_, DB>| {
                a.label(s.name.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(3))
                });
            };
            if matches!(s.style, Style::Line | Style::LinePoints) {
                // Each finite run is its own polyline (a NaN breaks the line).
                for run in s.points.split(|(x, y)| !(x.is_finite() && y.is_finite())) {
                    if run.len() < 2 {
                        continue;
                    }
                    let a = chart
                        .draw_series(LineSeries::new(run.iter().copied(), c.stroke_width(2)))
                        .map_err(e)?;
                    if !labelled {
                        label(a);
                        labelled = true;
                    }
                }
            }
            if matches!(s.style, Style::Points | Style::LinePoints) || !labelled {
                let a = chart
                    .draw_series(
                        s.points
                            .iter()
                            .filter(|(x, y)| x.is_finite() && y.is_finite())
                            .map(|&p| Circle::new(p, 3, c.filled())),
                    )
                    .map_err(e)?;
                if !labelled {
                    label(a);
                }
            }
        }
        if !self.series.is_empty() {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(160, 160, 160))
                .label_font(("sans-serif", 12))
                .draw()
                .map_err(e)?;
        }
        root.present().map_err(e)
    }

    fn err(&self, message: impl Into<String>) -> ChartError {
        ChartError {
            title: self.title.clone(),
            message: message.into(),
        }
    }

    /// The chart as a standalone SVG document.
    pub fn svg(&self) -> Result<String, ChartError> {
        if !font_ready() {
            return Err(self.err("the bundled font did not load"));
        }
        let mut s = String::new();
        {
            let root = SVGBackend::with_string(&mut s, SIZE).into_drawing_area();
            self.draw(&root).map_err(|m| self.err(m))?;
        }
        Ok(s)
    }

    /// The chart as a PNG image (RGB, 8 bit).
    pub fn png(&self) -> Result<Vec<u8>, ChartError> {
        if !font_ready() {
            return Err(self.err("the bundled font did not load"));
        }
        let (w, h) = SIZE;
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, SIZE).into_drawing_area();
            self.draw(&root).map_err(|m| self.err(m))?;
        }
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, w, h);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut wr = enc.write_header().map_err(|x| self.err(x.to_string()))?;
            wr.write_image_data(&rgb)
                .map_err(|x| self.err(x.to_string()))?;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Trial axes: a tick on every whole number, none between.
    #[test]
    fn integer_x_axes_tick_whole_numbers_only() {
        let c = Chart {
            title: "t".into(),
            series: vec![Series {
                name: "s".into(),
                points: (1..=7).map(|i| (f64::from(i), f64::from(i * 10))).collect(),
                style: Style::LinePoints,
            }],
            x_integer: true,
            ..Chart::default()
        };
        let svg = c.svg().expect("svg");
        let labels: Vec<&str> = svg
            .split("</text>")
            .filter_map(|t| t.rsplit('>').next())
            .map(str::trim)
            .collect();
        for i in 1..=7 {
            assert!(
                labels.contains(&i.to_string().as_str()),
                "tick {i}: {labels:?}"
            );
        }
        assert!(!labels.iter().any(|l| l.ends_with(".5")), "{labels:?}");
    }

    fn sample() -> Chart {
        Chart {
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
            x_integer: false,
        }
    }

    #[test]
    fn range_covers_data_and_references_with_a_margin() {
        let (x0, x1, y0, y1) = sample().range().expect("range");
        assert!(x0 < 0.0 && x1 > 4.0, "{x0} {x1}");
        assert!(
            y0 == 0.0 && y1 > 3.0,
            "y from zero, no negative data: {y0} {y1}"
        );
        assert_eq!(Chart::default().range(), None);
    }

    #[test]
    fn svg_breaks_lines_at_gaps_and_escapes_text() {
        let s = sample().svg().expect("svg");
        assert!(
            s.starts_with("<svg") && s.trim_end().ends_with("</svg>"),
            "{}",
            &s[..80]
        );
        // Two line runs for "one" plus the legend samples; two markers for "two".
        assert!(s.matches("<polyline").count() >= 2, "{s}");
        assert!(s.matches("<circle").count() >= 2);
        assert!(s.contains("a &lt; b"), "title escaped");
        let empty = Chart {
            title: "t".into(),
            ..Chart::default()
        }
        .svg()
        .expect("svg");
        assert!(empty.contains("no data"));
    }

    #[test]
    fn png_is_a_png_of_the_chart_size_with_ink() {
        let b = sample().png().expect("png");
        assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n");
        let dec = png::Decoder::new(std::io::Cursor::new(&b));
        let mut r = dec.read_info().expect("decode");
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).expect("frame");
        assert_eq!((info.width, info.height), SIZE);
        // Not blank: coloured pixels from the series and dark text.
        let px: Vec<&[u8]> = buf[..info.buffer_size()].chunks(3).collect();
        assert!(
            px.iter()
                .filter(|p| p[0] < 100 && p[1] < 100 && p[2] < 100)
                .count()
                > 200,
            "text and axes drawn"
        );
        assert!(
            px.iter().any(|p| p == &[31, 119, 180]),
            "first series colour present"
        );
    }
}
