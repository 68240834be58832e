//! `coworker inspect`: per recording its topics, types, counts, rates,
//! duration, time range and data-quality findings.

use super::{dataset_cell, load_cell, Lines, Outcome, Progress};
use crate::io::manifest::Manifest;
use crate::io::recording::{self, ReadOptions, RecordingInfo};
use anyhow::{Context, Result};
use std::io::Write;
use std::path::PathBuf;

/// `inspect`'s parameters.
#[derive(Debug, Clone)]
pub struct Inspect {
    /// Recordings (.mcap, rosbag2 directories, .csv) or dataset directories.
    pub paths: Vec<PathBuf>,
    /// Cell file (default: the dataset's cell.toml, else built-in defaults).
    pub cell: Option<PathBuf>,
    /// Worker-position topic (default: the cell's sensor.worker_topic).
    pub topic: Option<String>,
    /// JSON (an array of objects) instead of text.
    pub json: bool,
    /// The worker topic's messages as CSV (log_time_ns,stamp_ns,x,y,z).
    pub samples: bool,
    /// CSV layout of .csv recordings.
    pub csv: crate::io::csv_track::CsvSpec,
    /// Read paths that lie outside the dataset or bag directory.
    pub allow_outside_paths: bool,
    /// Who the worker is (overrides of the cell's `[sensor]`).
    pub worker: super::WorkerFlags,
    /// Print the message paths to positions in this topic's type (and the
    /// person-id fields beside them) instead of describing the recordings.
    pub schema: Option<String>,
    /// List only these topics (names, `*` matching any run of characters).
    pub topics: Vec<String>,
    /// Where errors of single recordings go.
    pub lines: Lines,
}

/// Describes every recording into `out`; a recording that cannot be read is
/// an error line (and an error object with `json`), and makes the call fail
/// after the others were described.
pub fn run(a: &Inspect, out: &mut dyn Write, bar: Progress) -> Result<Outcome> {
    // Expand dataset directories into their trials; each keeps its dataset's cell.
    let mut items: Vec<(PathBuf, Option<PathBuf>)> = Vec::new();
    for p in &a.paths {
        if p.is_dir() && p.join("manifest.toml").is_file() {
            let (m, mpath) = Manifest::load_with(p, super::path_policy(a.allow_outside_paths))
                .context("reading the dataset manifest")?;
            let root = mpath.parent().map(PathBuf::from).unwrap_or_default();
            let cell = dataset_cell(a.cell.as_deref(), Some(&root));
            for t in &m.trials {
                items.push((root.join(&t.path), cell.clone()));
            }
        } else {
            items.push((p.clone(), a.cell.clone()));
        }
    }
    let mut infos: Vec<serde_json::Value> = Vec::new();
    let (mut failed, mut warned) = (0usize, false);
    let mut cells: Vec<(Option<PathBuf>, crate::cell::Cell)> = Vec::new();
    for (i, (path, cell_path)) in items.iter().enumerate() {
        let cell = match cells.iter().find(|(p, _)| p == cell_path) {
            Some((_, c)) => c.clone(),
            None => {
                let c = a.worker.apply(load_cell(cell_path.as_deref())?)?;
                cells.push((cell_path.clone(), c.clone()));
                c
            }
        };
        let mut opts = ReadOptions::from_cell(&cell);
        opts.paths = super::path_policy(a.allow_outside_paths);
        opts.window = a.worker.window()?;
        if let Some(t) = &a.topic {
            opts.worker_topic = t.clone();
        }
        opts.csv = a.csv.clone();
        if let Some(topic) = &a.schema {
            print_schema(out, path, &opts, topic)?;
            continue;
        }
        if a.samples {
            let msgs = recording::worker_messages(path, &opts)
                .with_context(|| format!("reading worker samples from {}", path.display()))?;
            writeln!(out, "log_time_ns,stamp_ns,x,y,z")?;
            for m in msgs {
                let [x, y, z] = m.xyz;
                writeln!(out, "{},{},{x:?},{y:?},{z:?}", m.log_time_ns, m.stamp_ns)?;
            }
            continue;
        }
        let s = &cell.params().sensor;
        match recording::inspect(path, &opts, s.dt_s, s.max_gap_periods) {
            Ok(mut info) => {
                if !a.topics.is_empty() {
                    info.topics
                        .retain(|t| a.topics.iter().any(|p| glob(p, &t.name)));
                }
                warned |= info.has_warnings();
                if a.json {
                    infos.push(serde_json::to_value(&info)?);
                } else {
                    print_info(out, &info)?;
                }
            }
            Err(e) => {
                failed += 1;
                if a.json {
                    infos.push(serde_json::json!({"path": path, "error": e.to_string()}));
                }
                // Also on stderr with --json, so a piped run still shows what failed.
                bar.finish();
                a.lines.err(&format!("error: {e}"));
            }
        }
        bar.progress(
            i as u64 + 1,
            items.len() as u64,
            &path.display().to_string(),
        );
    }
    bar.finish();
    if a.json {
        serde_json::to_writer_pretty(&mut *out, &infos)?;
        writeln!(out)?;
    }
    if failed > 0 {
        anyhow::bail!("{failed} of {} recording(s) could not be read", items.len());
    }
    Ok(Outcome::from_warned(warned))
}

fn print_info(out: &mut dyn Write, i: &RecordingInfo) -> Result<()> {
    writeln!(
        out,
        "{}  [{:?}{}]  {:.2} s, {} bytes",
        i.path.display(),
        i.kind,
        if i.profile.is_empty() {
            String::new()
        } else {
            format!(", profile {}", i.profile)
        },
        i.duration_s,
        i.bytes
    )?;
    for t in &i.topics {
        writeln!(
            out,
            "  {:<24} {:<34} {:>8} msgs {:>8.2} Hz",
            t.name, t.type_name, t.count, t.rate_hz
        )?;
    }
    if i.issues.is_empty() {
        writeln!(out, "  quality: ok")?;
    }
    for q in &i.issues {
        let tag = if q.is_warning() { "warning" } else { "note" };
        match q.first_t_s {
            Some(t) => writeln!(out, "  {tag}: {} (first at {t:.3} s)", q.message)?,
            None => writeln!(out, "  {tag}: {}", q.message)?,
        }
    }
    Ok(())
}

/// `--schema TOPIC`: the message paths to positions in the topic's type.
fn print_schema(
    out: &mut dyn Write,
    path: &std::path::Path,
    opts: &ReadOptions,
    topic: &str,
) -> Result<()> {
    let chans = recording::channels(path, opts)?;
    let Some(ch) = chans.iter().find(|c| c.topic == topic) else {
        let have: Vec<String> = chans
            .iter()
            .map(|c| format!("{} ({})", c.topic, c.schema_name))
            .collect();
        anyhow::bail!(
            "{}: no topic {topic:?}; topics: {}",
            path.display(),
            if have.is_empty() {
                "(none)".into()
            } else {
                have.join(", ")
            }
        );
    };
    let paths = crate::io::msg::position_paths(&ch.schema_name, &ch.schema_text)
        .with_context(|| format!("{}: channel {topic:?}", path.display()))?;
    writeln!(
        out,
        "{}  {topic}  {}  ({})",
        path.display(),
        ch.schema_name,
        ch.message_encoding
    )?;
    if paths.is_empty() {
        writeln!(
            out,
            "  no positions (a message with numeric x and y, or a numeric array of 2-3)"
        )?;
    }
    for (p, ids) in paths {
        let ids = if ids.is_empty() {
            String::new()
        } else {
            format!("   person id: {}", ids.join(" | "))
        };
        writeln!(out, "  --worker {topic}{p}{ids}")?;
    }
    Ok(())
}

/// `*` matches any run of characters; everything else itself.
pub fn glob(pattern: &str, name: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    if parts.len() == 1 {
        return pattern == name;
    }
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if !name.starts_with(first) || name.len() < first.len() + last.len() || !name.ends_with(last) {
        return false;
    }
    let mut rest = &name[first.len()..name.len() - last.len()];
    for p in &parts[1..parts.len() - 1] {
        match rest.find(p) {
            Some(i) => rest = &rest[i + p.len()..],
            None => return false,
        }
    }
    true
}

#[cfg(test)]
mod tests {
    #[test]
    fn topic_globs() {
        use super::glob;
        assert!(glob("/tf", "/tf") && !glob("/tf", "/tf_static"));
        assert!(glob("/tf*", "/tf_static") && glob("/people/*", "/people/poses"));
        assert!(glob("*/markers", "/body_tracking/markers") && glob("/a*b*c", "/aXbYc"));
        assert!(!glob("/a*b*c", "/aXcYb") && !glob("/ab*ba", "/aba"));
    }
}
