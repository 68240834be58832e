//! CSV tracker exports: one row per detection, with configurable columns for
//! time (seconds, or a frame number and a frame rate), x, y (metres) and,
//! optionally, a person id.
//!
//! With the default [`CsvSpec`] the columns are found by name: time from the
//! first of `t_s`, `time_s`, `time`, `t`, `timestamp` (seconds); otherwise a
//! `frame` column with `frame_rate_hz` (29.97 by default, the CITR drone
//! footage). A file with more than one person id needs `person` to choose one.

use super::RecordingError;
use crate::track::Sample;
use std::path::Path;

/// Column layout of a CSV export.
#[derive(Debug, Clone, PartialEq)]
pub struct CsvSpec {
    /// Time column in seconds; `None` = auto-detect.
    pub time_column: Option<String>,
    /// Frame-number column used when there is no time column.
    pub frame_column: String,
    /// Frame rate for frame numbers, Hz.
    pub frame_rate_hz: f64,
    /// x column, m.
    pub x_column: String,
    /// y column, m.
    pub y_column: String,
    /// Person-id column, if any.
    pub id_column: Option<String>,
    /// Person id to keep (required when the file holds several).
    pub person: Option<String>,
    /// Field delimiter.
    pub delimiter: u8,
}

impl Default for CsvSpec {
    fn default() -> Self {
        Self {
            time_column: None,
            frame_column: "frame".into(),
            frame_rate_hz: 29.97,
            x_column: "x".into(),
            y_column: "y".into(),
            id_column: Some("id".into()),
            person: None,
            delimiter: b',',
        }
    }
}

enum TimeCol {
    Seconds(usize),
    Frame(usize),
}

/// Reads a CSV export; returns (origin ns, samples with times relative to the first row).
/// Unparseable numbers are errors naming the line; `nan`/`inf` values are kept
/// as non-finite samples so the quality check reports and drops them.
pub fn read(path: &Path, spec: &CsvSpec) -> Result<(i64, Vec<Sample>), RecordingError> {
    let err = |line: u64, reason: String| RecordingError::Csv {
        path: path.to_owned(),
        line,
        reason,
    };
    if !(spec.frame_rate_hz.is_finite() && spec.frame_rate_hz > 0.0) {
        return Err(err(
            0,
            format!("frame rate must be positive, got {}", spec.frame_rate_hz),
        ));
    }
    let mut rdr = csv::ReaderBuilder::new()
        .delimiter(spec.delimiter)
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| match e.into_kind() {
            csv::ErrorKind::Io(source) => RecordingError::Io {
                path: path.to_owned(),
                source,
            },
            k => err(1, format!("{k:?}")),
        })?;
    let headers = rdr.headers().map_err(|e| err(1, e.to_string()))?.clone();
    let find = |name: &str| headers.iter().position(|h| h.eq_ignore_ascii_case(name));
    let need = |name: &str| {
        find(name).ok_or_else(|| {
            err(
                1,
                format!(
                    "no column {name:?}; columns are: {}",
                    headers.iter().collect::<Vec<_>>().join(", ")
                ),
            )
        })
    };
    let time = match &spec.time_column {
        Some(c) => TimeCol::Seconds(need(c)?),
        None => match ["t_s", "time_s", "time", "t", "timestamp"]
            .iter()
            .find_map(|c| find(c))
        {
            Some(i) => TimeCol::Seconds(i),
            None => TimeCol::Frame(need(&spec.frame_column)?),
        },
    };
    let xi = need(&spec.x_column)?;
    let yi = need(&spec.y_column)?;
    let idi = spec.id_column.as_deref().and_then(find);
    let mut first_id: Option<String> = None;
    let mut rows: Vec<(f64, f64, f64)> = Vec::new();
    for (k, rec) in rdr.records().enumerate() {
        let line = k as u64 + 2;
        let rec = rec.map_err(|e| err(line, e.to_string()))?;
        if let Some(i) = idi {
            let id = rec.get(i).unwrap_or("");
            match (&spec.person, &first_id) {
                (Some(p), _) if p != id => continue,
                (None, None) => first_id = Some(id.to_owned()),
                (None, Some(f)) if f != id => {
                    return Err(err(
                        line,
                        format!("the file holds several person ids ({f:?}, {id:?}); choose one with --csv-person"),
                    ))
                }
                _ => {}
            }
        }
        let num = |i: usize, what: &str| -> Result<f64, RecordingError> {
            let s = rec.get(i).unwrap_or("");
            s.parse::<f64>()
                .map_err(|_| err(line, format!("{what} {s:?} is not a number")))
        };
        let t = match time {
            TimeCol::Seconds(i) => num(i, "time")?,
            TimeCol::Frame(i) => num(i, "frame")? / spec.frame_rate_hz,
        };
        rows.push((t, num(xi, "x")?, num(yi, "y")?));
    }
    if rows.is_empty() {
        return Err(RecordingError::Empty {
            path: path.to_owned(),
        });
    }
    let t0 = rows
        .iter()
        .map(|r| r.0)
        .find(|t| t.is_finite())
        .unwrap_or(0.0);
    let origin_ns = (t0 * 1e9).round() as i64;
    Ok((
        origin_ns,
        rows.into_iter()
            .map(|(t, x, y)| Sample { t_s: t - t0, x, y })
            .collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &str) -> tempfile::NamedTempFile {
        let f = tempfile::Builder::new()
            .suffix(".csv")
            .tempfile()
            .expect("tmp");
        std::fs::write(f.path(), text).expect("write");
        f
    }

    #[test]
    fn frame_numbers_at_29_97() {
        let f = write("frame,id,x,y,type\n35,1,1.0,2.0,ped\n36,1,1.5,2.5,ped\n");
        let (o, s) = read(f.path(), &CsvSpec::default()).expect("reads");
        assert_eq!(o, (35.0 / 29.97 * 1e9_f64).round() as i64);
        assert_eq!(s.len(), 2);
        assert!((s[1].t_s - 1.0 / 29.97).abs() < 1e-12);
        assert_eq!((s[1].x, s[1].y), (1.5, 2.5));
    }

    #[test]
    fn time_column_nan_kept_and_bad_number_named() {
        let f = write("time,x,y\n0.0,1,2\n0.03,nan,2\n");
        let (_, s) = read(f.path(), &CsvSpec::default()).expect("reads");
        assert!(s[1].x.is_nan());
        let f = write("time,x,y\n0.0,1,2\n0.03,abc,2\n");
        let e = read(f.path(), &CsvSpec::default()).expect_err("bad");
        let m = e.to_string();
        assert!(m.contains(":3:") && m.contains("\"abc\""), "{m}");
    }

    #[test]
    fn several_people_need_a_choice() {
        let f = write("frame,id,x,y\n1,1,0,0\n1,2,5,5\n2,1,0.1,0\n");
        let e = read(f.path(), &CsvSpec::default()).expect_err("ambiguous");
        assert!(e.to_string().contains("--csv-person"), "{e}");
        let spec = CsvSpec {
            person: Some("2".into()),
            ..CsvSpec::default()
        };
        let (_, s) = read(f.path(), &spec).expect("reads");
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].x, 5.0);
    }

    #[test]
    fn missing_column_lists_the_columns() {
        let f = write("a,b\n1,2\n");
        let e = read(f.path(), &CsvSpec::default()).expect_err("no columns");
        assert!(e.to_string().contains("columns are: a, b"), "{e}");
    }
}
