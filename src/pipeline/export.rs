//! `export`: the values of message paths, per recording and path, as CSV
//! and Parquet (what users otherwise ask of bag tools). One row per value:
//! a message gives one row per element of the path's slice, with the
//! person id when `--person-id` names one. Values are written raw: a
//! string from the recording lands in the CSV as recorded (quoted per RFC
//! 4180, not escaped against spreadsheet formulas; open untrusted exports
//! as data, not in a spreadsheet that evaluates them).

use super::{Lines, Outcome, Progress};
use crate::io::mcap_scan::ChannelInfo;
use crate::io::msg::path::{parse_relative, MessagePath, Want};
use crate::io::msg::{ExportValue, Extract, Selector};
use crate::io::recording::{for_each_topic_message, ReadOptions};
use crate::io::table::write_parquet;
use crate::io::RecordingError;
use anyhow::{bail, Context, Result};
use polars::prelude::Column;
use std::path::PathBuf;

/// Format name of the exported Parquet tables.
pub const EXPORT_FORMAT: &str = "coworker.export";
/// Their schema version.
pub const EXPORT_SCHEMA: u32 = 1;

/// `export`'s parameters.
#[derive(Debug, Clone)]
pub struct Export {
    /// Recordings (.mcap or rosbag2 directories).
    pub recordings: Vec<PathBuf>,
    /// Message paths to export.
    pub paths: Vec<String>,
    /// Person-id path relative to each element of a path's last slice.
    pub person_id: Option<String>,
    /// Integer ids are divided by this.
    pub person_id_divisor: Option<i64>,
    /// Output directory: `<out>/<recording>/<path>.{csv,parquet}`.
    pub out: PathBuf,
    /// Replace existing files.
    pub force: bool,
    /// Read bag data files that lie outside the bag directory.
    pub allow_outside_paths: bool,
    /// Where the summary lines go.
    pub lines: Lines,
}

/// A file-name slug of a message path (`/people.people[:].position` ->
/// `people_people_position`).
fn slug(p: &str) -> String {
    let mut s = String::new();
    for c in p.chars() {
        if c.is_ascii_alphanumeric() || c == '-' {
            s.push(c);
        } else if !s.ends_with('_') && !s.is_empty() {
            s.push('_');
        }
    }
    let s = s.trim_end_matches('_');
    if s.is_empty() {
        "path".into()
    } else {
        s.chars().take(100).collect()
    }
}

/// RFC 4180 quoting (raw value otherwise).
fn csv_raw(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Exports every path of every recording.
pub fn run(a: &Export, bar: Progress) -> Result<Outcome> {
    if a.paths.is_empty() {
        bail!("export needs at least one --path");
    }
    let id = a
        .person_id
        .as_ref()
        .map(|p| parse_relative(p).map(|s| (p.clone(), s)))
        .transpose()?;
    let sels: Vec<Selector> = a
        .paths
        .iter()
        .map(|p| {
            Ok(Selector {
                worker: MessagePath::parse(p)?,
                person_id: id.clone(),
                person_id_divisor: a.person_id_divisor,
            })
        })
        .collect::<Result<_, crate::io::msg::path::PathError>>()?;
    let mut opts = ReadOptions::from_cell(&crate::cell::CellParams::default().check()?);
    opts.paths = super::path_policy(a.allow_outside_paths);
    let total = (a.recordings.len() * sels.len()) as u64;
    let (mut n, mut warned) = (0, false);
    for rec in &a.recordings {
        let stem = rec
            .file_name()
            .map(|s| s.to_string_lossy().trim_end_matches(".mcap").to_string())
            .unwrap_or_else(|| "recording".into());
        let dir = crate::io::untrusted::out_path(&a.out, &[&crate::report::html::slug(&stem)])?;
        for (sel, text) in sels.iter().zip(&a.paths) {
            let base = dir.join(slug(text));
            let (csv_path, pq_path) = (base.with_extension("csv"), base.with_extension("parquet"));
            for p in [&csv_path, &pq_path] {
                if p.exists() && !a.force {
                    bail!("{} already exists; pass --force to replace it", p.display());
                }
            }
            let rows = match read_rows(rec, &opts, sel)
                .with_context(|| format!("exporting {text} from {}", rec.display()))?
            {
                Some(r) => r,
                None => {
                    warned = true;
                    a.lines.err(&format!(
                        "warning: {}: no topic {:?}; {text} not exported",
                        rec.display(),
                        sel.worker.topic
                    ));
                    continue;
                }
            };
            write(&rows, &csv_path, &pq_path, rec, text)?;
            a.lines.out(&format!(
                "{}: {} rows of {text} -> {} (raw values)",
                rec.display(),
                rows.values.len(),
                csv_path.display()
            ));
            n += 1;
            bar.progress(n, total, text);
        }
    }
    bar.finish();
    Ok(Outcome::from_warned(warned))
}

/// The rows of one path in one recording.
struct Rows {
    log_ns: Vec<u64>,
    stamp_ns: Vec<Option<i64>>,
    person: Vec<Option<String>>,
    values: Vec<ExportValue>,
    has_id: bool,
}

/// None when the recording has no such topic.
fn read_rows(rec: &std::path::Path, opts: &ReadOptions, sel: &Selector) -> Result<Option<Rows>> {
    let mut rows = Rows {
        log_ns: Vec::new(),
        stamp_ns: Vec::new(),
        person: Vec::new(),
        values: Vec::new(),
        has_id: sel.person_id.is_some(),
    };
    let mut chans: Vec<(u16, Extract)> = Vec::new();
    let mut seen = false;
    let mut index = 0usize;
    for_each_topic_message(
        rec,
        opts.record_length_limit,
        |ch: &ChannelInfo, log_ns, data| {
            if ch.topic != sel.worker.topic {
                return Ok(());
            }
            seen = true;
            let k = match chans.iter().position(|(i, _)| *i == ch.id) {
                Some(k) => k,
                None => {
                    let x = Extract::with_want(
                        &ch.schema_name,
                        &ch.schema_text,
                        crate::io::people::wire_of(rec, ch)?,
                        sel,
                        opts.max_array_len,
                        Want::Any,
                    )
                    .map_err(|source| RecordingError::Channel {
                        path: rec.to_owned(),
                        topic: ch.topic.clone(),
                        type_name: ch.schema_name.clone(),
                        source: Box::new(source),
                    })?;
                    chans.push((ch.id, x));
                    chans.len() - 1
                }
            };
            let (stamp, vals) =
                chans[k]
                    .1
                    .values(data)
                    .map_err(|source| RecordingError::BadDynamic {
                        path: rec.to_owned(),
                        topic: ch.topic.clone(),
                        index,
                        log_time_ns: log_ns,
                        source: Box::new(source),
                    })?;
            index += 1;
            for (id, v) in vals {
                rows.log_ns.push(log_ns);
                rows.stamp_ns.push(stamp);
                rows.person.push(id.map(|i| i.to_string()));
                rows.values.push(v);
            }
            Ok(())
        },
    )?;
    Ok(seen.then_some(rows))
}

fn write(
    rows: &Rows,
    csv_path: &std::path::Path,
    pq_path: &std::path::Path,
    rec: &std::path::Path,
    text: &str,
) -> Result<()> {
    let point = matches!(rows.values.first(), Some(ExportValue::Point(_)));
    let mut header = vec!["log_time_ns", "stamp_ns"];
    if rows.has_id {
        header.push("person_id");
    }
    if point {
        header.extend(["x", "y", "z"]);
    } else {
        header.push("value");
    }
    let mut csv = header.join(",");
    csv.push('\n');
    for i in 0..rows.values.len() {
        let mut cells = vec![
            rows.log_ns[i].to_string(),
            rows.stamp_ns[i].map(|s| s.to_string()).unwrap_or_default(),
        ];
        if rows.has_id {
            cells.push(csv_raw(rows.person[i].as_deref().unwrap_or("")));
        }
        match &rows.values[i] {
            ExportValue::Point(p) => cells.extend(p.iter().map(|v| format!("{v:?}"))),
            ExportValue::Float(v) => cells.push(format!("{v:?}")),
            ExportValue::Int(v) => cells.push(v.to_string()),
            ExportValue::UInt(v) => cells.push(v.to_string()),
            ExportValue::Bool(v) => cells.push(v.to_string()),
            ExportValue::Text(s) => cells.push(csv_raw(s)),
        }
        csv.push_str(&cells.join(","));
        csv.push('\n');
    }
    crate::io::atomic::write_file(csv_path, csv.as_bytes())
        .with_context(|| format!("writing {}", csv_path.display()))?;
    let mut cols = vec![
        Column::new("log_time_ns".into(), &rows.log_ns),
        Column::new("stamp_ns".into(), &rows.stamp_ns),
    ];
    if rows.has_id {
        cols.push(Column::new("person_id".into(), &rows.person));
    }
    if point {
        for (k, n) in ["x", "y", "z"].into_iter().enumerate() {
            let v: Vec<f64> = rows
                .values
                .iter()
                .map(|e| {
                    if let ExportValue::Point(p) = e {
                        p[k]
                    } else {
                        f64::NAN
                    }
                })
                .collect();
            cols.push(Column::new(n.into(), v));
        }
    } else {
        let text: Option<Vec<String>> = rows
            .values
            .iter()
            .map(|v| match v {
                ExportValue::Text(s) => Some(s.clone()),
                _ => None,
            })
            .collect();
        let ints: Option<Vec<i64>> = rows
            .values
            .iter()
            .map(|v| match v {
                ExportValue::Int(i) => Some(*i),
                ExportValue::UInt(u) => i64::try_from(*u).ok(),
                _ => None,
            })
            .collect();
        cols.push(match (text, ints) {
            (Some(t), _) if !t.is_empty() => Column::new("value".into(), t),
            (_, Some(i)) if !i.is_empty() => Column::new("value".into(), i),
            _ => Column::new(
                "value".into(),
                rows.values
                    .iter()
                    .map(|v| match v {
                        ExportValue::Float(f) => *f,
                        ExportValue::Int(i) => *i as f64,
                        ExportValue::UInt(u) => *u as f64,
                        ExportValue::Bool(b) => f64::from(u8::from(*b)),
                        _ => f64::NAN,
                    })
                    .collect::<Vec<f64>>(),
            ),
        });
    }
    let prov = serde_json::json!({"command": "coworker export", "recording": rec.to_string_lossy(), "path": text, "raw_values": true}).to_string();
    write_parquet(pq_path, cols, EXPORT_FORMAT, EXPORT_SCHEMA, &prov)?;
    Ok(())
}
