//! The safety-review page as data: a verdict, then sections of tables,
//! plots and paragraphs, rendered to one self-contained HTML page, a
//! Markdown report, and the table and plot files beside them. Pure: the
//! caller writes what [`Page::render`] returns.
//!
//! Sections are built by whoever owns the numbers (the run's stages,
//! later features) and appended in order; a table longer than
//! [`COLLAPSE_ROWS`] is folded into a `<details>` element with its CSV and
//! Parquet files linked, so the page opens on what a reviewer reads first.

use super::chart::{Chart, ChartError};
use super::escape_html;
use super::html::{csp_meta, Ids};
use super::Table;
use std::fmt::Write as _;

/// Tables with more rows than this are collapsed on the page.
pub const COLLAPSE_ROWS: usize = 20;

/// One element of a section.
#[derive(Debug, Clone)]
pub enum Block {
    /// A table, also written as `tables/<name>.{csv,md,parquet}`.
    Table {
        /// File and element name (slugged).
        name: String,
        /// Heading.
        title: String,
        /// What the table shows and how each column is defined.
        note: String,
        /// The rows.
        table: Table,
    },
    /// Plots side by side (one is a full-width plot), each also written as
    /// `plots/<name>.{svg,png}`.
    Plots(Vec<Plot>),
    /// A paragraph of text.
    Text(String),
}

/// A plot of a [`Block::Plots`].
#[derive(Debug, Clone)]
pub struct Plot {
    /// File and element name (slugged).
    pub name: String,
    /// The chart.
    pub chart: Chart,
    /// What it shows.
    pub caption: String,
}

impl Block {
    /// A table block.
    pub fn table(name: &str, title: &str, table: Table, note: &str) -> Self {
        Self::Table {
            name: name.into(),
            title: title.into(),
            note: note.into(),
            table,
        }
    }

    /// One full-width plot.
    pub fn plot(name: &str, chart: Chart, caption: &str) -> Self {
        Self::Plots(vec![Plot {
            name: name.into(),
            chart,
            caption: caption.into(),
        }])
    }
}

/// A titled part of the page.
#[derive(Debug, Clone, Default)]
pub struct Section {
    /// Element id.
    pub id: String,
    /// Heading.
    pub title: String,
    /// Blocks in order.
    pub blocks: Vec<Block>,
}

impl Section {
    /// An empty section.
    pub fn new(id: &str, title: &str) -> Self {
        Self {
            id: id.into(),
            title: title.into(),
            blocks: Vec::new(),
        }
    }

    /// Appends a block.
    pub fn push(&mut self, b: Block) -> &mut Self {
        self.blocks.push(b);
        self
    }
}

/// The whole page.
#[derive(Debug, Clone, Default)]
pub struct Page {
    /// What was reviewed (the run directory).
    pub title: String,
    /// `PASS` or `FAIL`.
    pub verdict: String,
    /// One line under the verdict: why, in numbers.
    pub summary: String,
    /// Who wrote the page.
    pub written_by: String,
    /// Terms the page uses, each with its definition.
    pub definitions: Vec<(String, String)>,
    /// What was run (the run record), shown at the end.
    pub provenance: String,
    /// Sections in order.
    pub sections: Vec<Section>,
}

/// A table as written beside the page.
#[derive(Debug, Clone)]
pub struct TableFile {
    /// Slugged file name, without extension.
    pub name: String,
    /// Heading.
    pub title: String,
    /// The rows.
    pub table: Table,
    /// `tables/<name>.md`: heading, note and the Markdown table.
    pub markdown: String,
}

/// A plot as written beside the page.
#[derive(Debug, Clone)]
pub struct PlotFile {
    /// Slugged file name, without extension.
    pub name: String,
    /// SVG document.
    pub svg: String,
    /// PNG bytes.
    pub png: Vec<u8>,
}

/// What [`Page::render`] returns.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// `index.html`.
    pub html: String,
    /// `report.md`.
    pub markdown: String,
    /// Every table, in page order.
    pub tables: Vec<TableFile>,
    /// Every plot, in page order.
    pub plots: Vec<PlotFile>,
}

/// The page's one script (allowed by the Content-Security-Policy by its
/// hash): a self-check for headless review. It counts the plots laid out at
/// a visible size, whether the verdict and a plot are inside the first
/// screen, and whether the page is wider than the window.
pub const PAGE_SCRIPT: &str = "\n// Self-check for headless review.\nvar figs = document.querySelectorAll('figure svg'), shown = 0, first = 0, h = window.innerHeight;\nfigs.forEach(function (s) { var b = s.getBoundingClientRect(); if (b.width > 100 && b.height > 100) { shown++; if (b.top >= 0 && b.bottom <= h) first++; } });\nvar v = document.querySelector('.verdict').getBoundingClientRect();\ndocument.body.setAttribute('data-plots-rendered', shown + '/' + figs.length);\ndocument.body.setAttribute('data-first-screen', 'verdict=' + (v.bottom <= h ? 1 : 0) + ';plots=' + first + ';height=' + h);\ndocument.body.setAttribute('data-overflow-x', document.documentElement.scrollWidth > window.innerWidth ? '1' : '0');\n";

const STYLE: &str = "body{font-family:sans-serif;max-width:1180px;margin:0.6em auto;padding:0 1em;color:#222}\nh1{font-size:1.3em;margin:0.2em 0}\nh2{font-size:1.25em;margin:1.4em 0 0.3em;border-bottom:1px solid #ddd}\nh3{font-size:1.02em;margin:0.8em 0 0.2em}\ntable{border-collapse:collapse;margin:0.3em 0 0.6em;font-size:13px;display:block;overflow-x:auto;max-width:100%}\nth,td{border:1px solid #ccc;padding:2px 7px;text-align:left}\nth{background:#f0f0f0}\n.plots{display:flex;flex-wrap:wrap;gap:0 1em}\nfigure{margin:0.3em 0;flex:1 1 480px;min-width:0}\nfigure svg{width:100%;height:auto;max-width:720px;max-height:310px}\nfigcaption{font-size:13px;color:#444}\n.verdict{font-size:1.45em;font-weight:bold;padding:0.1em 0.5em;display:inline-block;margin:0.1em 0}\n.pass{background:#e3f4e1;color:#1d5e1a}\n.fail{background:#fbe3e1;color:#8a1c12}\n.summary{margin:0.2em 0 0.3em}\ndetails{margin:0.3em 0 1em}\nsummary{cursor:pointer}\nnav{font-size:13px;margin:0.3em 0}\npre{background:#f7f7f7;padding:1em;overflow:auto;font-size:12px}\np.note{font-size:13px;color:#333;margin:0.1em 0 0.3em}";

impl Page {
    /// Renders the page, its Markdown and its files; plots are drawn here.
    pub fn render(&self) -> Result<Rendered, ChartError> {
        let mut ids = Ids::new();
        let mut body = String::new();
        let mut md = String::from("# coworker safety-review report\n\n");
        let _ = writeln!(md, "Overall: {}\n\n{}\n", self.verdict, self.summary);
        let (mut tables, mut plots) = (Vec::new(), Vec::new());
        let mut nav = Vec::new();
        for s in &self.sections {
            let sid = ids.id(&format!("section-{}", s.id));
            nav.push(format!("<a href=\"#{sid}\">{}</a>", escape_html(&s.title)));
            let _ = writeln!(body, "<h2 id=\"{sid}\">{}</h2>", escape_html(&s.title));
            for b in &s.blocks {
                match b {
                    Block::Text(t) => {
                        let _ = writeln!(body, "<p>{}</p>", escape_html(t));
                        let _ = writeln!(md, "{t}\n");
                    }
                    Block::Table {
                        name,
                        title,
                        note,
                        table,
                    } => {
                        // Table and plot names can carry dataset names: one
                        // slug for the file names and the element id.
                        let name = ids.id(name);
                        let tmd = format!("## {title}\n\n{note}\n\n{}", table.markdown());
                        md.push_str(&tmd);
                        md.push('\n');
                        let head = format!(
                            "<h3 id=\"{name}\">{}</h3>\n<p class=\"note\">{}</p>\n",
                            escape_html(title),
                            escape_html(note)
                        );
                        body.push_str(&head);
                        if table.rows.len() > COLLAPSE_ROWS {
                            let _ = writeln!(
                                body,
                                "<details><summary>{} rows (also <a href=\"tables/{name}.csv\">CSV</a>, <a href=\"tables/{name}.parquet\">Parquet</a>)</summary>\n{}</details>",
                                table.rows.len(),
                                table.html()
                            );
                        } else {
                            body.push_str(&table.html());
                        }
                        tables.push(TableFile {
                            name,
                            title: title.clone(),
                            table: table.clone(),
                            markdown: tmd,
                        });
                    }
                    Block::Plots(ps) => {
                        body.push_str("<div class=\"plots\">\n");
                        for p in ps {
                            let name = ids.id(&format!("plot-{}", p.name));
                            let name = name.strip_prefix("plot-").unwrap_or(&name).to_string();
                            let svg = p.chart.svg()?;
                            // Inline in the page without any XML prolog.
                            let inline = svg.find("<svg").map_or(svg.as_str(), |i| &svg[i..]);
                            let _ = writeln!(
                                body,
                                "<figure id=\"plot-{name}\">{inline}<figcaption>{}</figcaption></figure>",
                                escape_html(&p.caption)
                            );
                            let _ = writeln!(md, "![{}](plots/{name}.svg)\n", p.caption);
                            plots.push(PlotFile {
                                png: p.chart.png()?,
                                svg,
                                name,
                            });
                        }
                        body.push_str("</div>\n");
                    }
                }
            }
        }
        let defs: String = self
            .definitions
            .iter()
            .map(|(k, v)| format!("<li><b>{}</b>: {}</li>\n", escape_html(k), escape_html(v)))
            .collect();
        let class = if self.verdict == "PASS" {
            "pass"
        } else {
            "fail"
        };
        let html = format!(
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n{csp}\n<title>coworker safety review: {title}</title>\n<style>\n{STYLE}\n</style>\n</head>\n<body>\n<h1>coworker safety review: {title}</h1>\n<p class=\"verdict {class}\">Overall: {verdict}</p>\n<p class=\"summary\">{summary}</p>\n<nav>{nav}</nav>\n{body}<h2 id=\"definitions\">Definitions</h2>\n<ul>\n{defs}</ul>\n<p>Written by {by}. Every number on this page is read from the run directory's versioned files; the tables are also in <code>tables/</code> (CSV, Markdown, Parquet) and the plots in <code>plots/</code> (SVG and PNG).</p>\n<details><summary>What was run</summary>\n<pre>{prov}</pre>\n</details>\n<script>{script}</script>\n</body>\n</html>\n",
            csp = csp_meta(PAGE_SCRIPT),
            title = escape_html(&self.title),
            verdict = escape_html(&self.verdict),
            summary = escape_html(&self.summary),
            nav = nav.join(" · "),
            by = escape_html(&self.written_by),
            prov = escape_html(&self.provenance),
            script = PAGE_SCRIPT,
        );
        Ok(Rendered {
            html,
            markdown: md,
            tables,
            plots,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::chart::{Series, Style};

    fn page(rows: usize) -> Page {
        let mut t = Table::new(&["trial", "value"]);
        for i in 0..rows {
            t.push(vec![i.to_string(), "<b>".into()]);
        }
        let mut s = Section::new("main", "Main & more");
        s.push(Block::table("a table", "A table", t, "note <i>"))
            .push(Block::plot(
                "a plot",
                Chart {
                    title: "p".into(),
                    series: vec![Series {
                        name: "s".into(),
                        points: vec![(1.0, 1.0), (2.0, 3.0)],
                        style: Style::LinePoints,
                    }],
                    ..Chart::default()
                },
                "caption",
            ));
        Page {
            title: "run".into(),
            verdict: "FAIL".into(),
            summary: "why".into(),
            sections: vec![s],
            ..Page::default()
        }
    }

    #[test]
    fn long_tables_collapse_and_link_their_files() {
        let r = page(COLLAPSE_ROWS + 1).render().expect("render");
        assert!(r.html.contains("<details><summary>21 rows"));
        let (t, p) = (&r.tables[0].name, &r.plots[0].name);
        assert!(!t.contains(' ') && !p.contains(' '), "{t} {p}");
        assert!(r.html.contains(&format!("href=\"tables/{t}.csv\"")));
        assert!(r.html.contains(&format!("href=\"tables/{t}.parquet\"")));
        assert!(r.html.contains(&format!("<figure id=\"plot-{p}\"><svg")));
        // Text is escaped everywhere it lands.
        assert!(r.html.contains("Main &amp; more") && r.html.contains("note &lt;i&gt;"));
        assert!(r.html.contains("<td>&lt;b&gt;</td>") && !r.html.contains("<td><b>"));
        let short = page(COLLAPSE_ROWS).render().expect("render");
        assert!(!short.html.contains("rows (also"));
        assert!(short.html.contains("class=\"verdict fail\""));
        assert!(short
            .markdown
            .starts_with("# coworker safety-review report\n\nOverall: FAIL"));
        assert!(short.tables[0]
            .markdown
            .starts_with("## A table\n\nnote <i>\n\n|"));
    }
}
