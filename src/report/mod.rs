//! Safety-review reporting, pure: tables as typed rows rendered to Markdown,
//! CSV and HTML, SVG line/scatter charts, the ROC AUC of a score, and the
//! intervals where a separation signal stays below a requirement. No I/O:
//! the `report` command reads the run's files and writes what these build.

pub mod chart;
pub mod html;
pub mod page;

use std::fmt::Write as _;

/// A table: a header and rows of already formatted cells.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    /// Column names.
    pub header: Vec<String>,
    /// Rows, each as long as the header.
    pub rows: Vec<Vec<String>>,
}

impl Table {
    /// An empty table with these columns.
    pub fn new(header: &[&str]) -> Self {
        Self {
            header: header.iter().map(|s| s.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    /// Appends a row (panics in debug builds if its length is wrong).
    pub fn push(&mut self, row: Vec<String>) {
        debug_assert_eq!(row.len(), self.header.len());
        self.rows.push(row);
    }

    /// GitHub-flavoured Markdown (pipes in cells escaped).
    pub fn markdown(&self) -> String {
        let esc = |s: &str| s.replace('|', "\\|");
        let mut out = String::new();
        let _ = writeln!(
            out,
            "| {} |",
            self.header
                .iter()
                .map(|h| esc(h))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        let _ = writeln!(out, "|{}|", vec!["---"; self.header.len()].join("|"));
        for r in &self.rows {
            let _ = writeln!(
                out,
                "| {} |",
                r.iter().map(|c| esc(c)).collect::<Vec<_>>().join(" | ")
            );
        }
        out
    }

    /// An HTML `<table>` (cells escaped).
    pub fn html(&self) -> String {
        let mut out = String::from("<table>\n<thead><tr>");
        for h in &self.header {
            let _ = write!(out, "<th>{}</th>", escape_html(h));
        }
        out.push_str("</tr></thead>\n<tbody>\n");
        for r in &self.rows {
            out.push_str("<tr>");
            for c in r {
                let _ = write!(out, "<td>{}</td>", escape_html(c));
            }
            out.push_str("</tr>\n");
        }
        out.push_str("</tbody>\n</table>\n");
        out
    }
}

/// Escapes `& < > " '` for HTML text and attributes ([`html::escape`]).
pub fn escape_html(s: &str) -> String {
    html::escape(s)
}

/// ROC AUC of `score` separating positives from negatives: the probability
/// that a random positive scores above a random negative, ties counting
/// half (the Mann-Whitney statistic). None without both classes or with a
/// non-finite score.
pub fn roc_auc(scored: &[(f64, bool)]) -> Option<f64> {
    if scored.iter().any(|(s, _)| !s.is_finite()) {
        return None;
    }
    let pos: Vec<f64> = scored.iter().filter(|x| x.1).map(|x| x.0).collect();
    let neg: Vec<f64> = scored.iter().filter(|x| !x.1).map(|x| x.0).collect();
    if pos.is_empty() || neg.is_empty() {
        return None;
    }
    let mut wins = 0.0;
    for p in &pos {
        for n in &neg {
            wins += if p > n {
                1.0
            } else if p == n {
                0.5
            } else {
                0.0
            };
        }
    }
    Some(wins / (pos.len() * neg.len()) as f64)
}

/// An interval where a signal stayed below a threshold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BelowInterval {
    /// First sample time below, s.
    pub start_s: f64,
    /// Last sample time below, s.
    pub end_s: f64,
    /// Smallest value in the interval.
    pub min_value: f64,
    /// Time of the smallest value, s.
    pub min_at_s: f64,
}

/// Maximal runs of samples with `value < threshold` (and `active`), in time
/// order. `t`, `value` and `active` have equal lengths.
pub fn intervals_below(
    t: &[f64],
    value: &[f64],
    active: &[bool],
    threshold: f64,
) -> Vec<BelowInterval> {
    let mut out = Vec::new();
    let mut cur: Option<BelowInterval> = None;
    for ((&ti, &v), &on) in t.iter().zip(value).zip(active) {
        if on && v < threshold {
            match cur.as_mut() {
                Some(c) => {
                    c.end_s = ti;
                    if v < c.min_value {
                        c.min_value = v;
                        c.min_at_s = ti;
                    }
                }
                None => {
                    cur = Some(BelowInterval {
                        start_s: ti,
                        end_s: ti,
                        min_value: v,
                        min_at_s: ti,
                    })
                }
            }
        } else if let Some(c) = cur.take() {
            out.push(c);
        }
    }
    out.extend(cur);
    out
}

/// Mean of the finite values; None when there are none.
pub fn mean(v: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v.into_iter().filter(|x| x.is_finite()) {
        s += x;
        n += 1;
    }
    (n > 0).then(|| s / n as f64)
}

/// Formats an optional number with `digits` decimals ("" for None).
pub fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}")).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auc_by_hand() {
        // Positives 3, 5; negatives 1, 4: pairs (3>1), (3<4), (5>1), (5>4) -> 3/4.
        let s = [(3.0, true), (5.0, true), (1.0, false), (4.0, false)];
        assert_eq!(roc_auc(&s), Some(0.75));
        // A tie counts half.
        assert_eq!(roc_auc(&[(1.0, true), (1.0, false)]), Some(0.5));
        // Perfect and reversed separation.
        assert_eq!(roc_auc(&[(2.0, true), (1.0, false)]), Some(1.0));
        assert_eq!(roc_auc(&[(0.0, true), (1.0, false)]), Some(0.0));
        assert_eq!(roc_auc(&[(1.0, true)]), None);
        assert_eq!(roc_auc(&[(f64::NAN, true), (1.0, false)]), None);
    }

    #[test]
    fn intervals_are_maximal_runs_below() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let v = [0.5, 0.2, 0.1, 0.4, 0.25, 0.29, 0.2];
        let on = [true, true, true, true, true, true, false];
        let iv = intervals_below(&t, &v, &on, 0.3);
        assert_eq!(iv.len(), 2);
        assert_eq!(
            (iv[0].start_s, iv[0].end_s, iv[0].min_value, iv[0].min_at_s),
            (1.0, 2.0, 0.1, 2.0)
        );
        // The last run ends where `active` goes false.
        assert_eq!(
            (iv[1].start_s, iv[1].end_s, iv[1].min_value),
            (4.0, 5.0, 0.25)
        );
        assert!(intervals_below(&t, &v, &on, 0.05).is_empty());
    }

    #[test]
    fn markdown_and_html_escape() {
        let mut t = Table::new(&["a", "b|c"]);
        t.push(vec!["<x>".into(), "1|2".into()]);
        let md = t.markdown();
        assert!(md.contains("| a | b\\|c |"), "{md}");
        assert!(md.contains("| <x> | 1\\|2 |"), "{md}");
        assert!(t.html().contains("<td>&lt;x&gt;</td>"));
    }

    #[test]
    fn mean_skips_non_finite() {
        assert_eq!(mean([1.0, f64::NAN, 3.0]), Some(2.0));
        assert_eq!(mean(std::iter::empty()), None);
    }
}
