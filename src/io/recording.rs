//! Opening any supported recording: a plain `.mcap` file, a rosbag2 directory
//! with MCAP storage, or a `.csv` tracker export. Two operations: [`inspect`]
//! (topics, counts, rates, data quality) and [`read_worker`] (the worker's raw
//! position samples).

use super::csv_track::{self, CsvSpec};
use super::mcap_scan::{ChannelInfo, ScanEnd, ScanSummary};
use super::{cdr, rosbag2, RecordingError};
use crate::cell::PositionType;
use crate::track::{self, Issue, IssueKind, Sample};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The kind of a recording path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// A single MCAP file.
    Mcap,
    /// A rosbag2 directory.
    Rosbag2,
    /// A CSV tracker export.
    Csv,
    /// A ROS 1 bag (format 2.0).
    Ros1Bag,
    /// A rosbag2 sqlite3 file (`.db3`) on its own.
    Db3,
}

/// One end of a time window: seconds from the recording's first message,
/// or an absolute time (ns since the epoch, from RFC 3339).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Bound {
    /// Seconds after the first message's log time.
    FromStart(f64),
    /// Log time, ns since the epoch.
    At(i64),
}

impl Bound {
    /// `12.5` (seconds from the first message) or an RFC 3339 time
    /// (`2026-01-05T09:00:30Z`, `...+01:00`, fractional seconds allowed).
    pub fn parse(text: &str) -> Result<Self, String> {
        let t = text.trim();
        if let Ok(s) = t.parse::<f64>() {
            return if s.is_finite() && s >= 0.0 {
                Ok(Self::FromStart(s))
            } else {
                Err(format!(
                    "{text:?}: seconds from the first message must be >= 0"
                ))
            };
        }
        rfc3339_ns(t).map(Self::At).ok_or_else(|| {
            format!("{text:?} is neither seconds from the first message nor an RFC 3339 time such as 2026-01-05T09:00:30Z")
        })
    }

    fn ns(self, origin_ns: u64) -> i64 {
        match self {
            Self::FromStart(s) => origin_ns as i64 + (s * 1e9).round() as i64,
            Self::At(ns) => ns,
        }
    }
}

/// `YYYY-MM-DDTHH:MM:SS[.f](Z|+HH:MM|-HH:MM)` -> ns since the epoch.
pub fn rfc3339_ns(t: &str) -> Option<i64> {
    let b = t.as_bytes();
    if b.len() < 20
        || b[4] != b'-'
        || b[7] != b'-'
        || !matches!(b[10], b'T' | b't' | b' ')
        || b[13] != b':'
        || b[16] != b':'
    {
        return None;
    }
    let num = |r: std::ops::Range<usize>| t.get(r)?.parse::<i64>().ok();
    let (y, mo, d, h, mi, se) = (
        num(0..4)?,
        num(5..7)?,
        num(8..10)?,
        num(11..13)?,
        num(14..16)?,
        num(17..19)?,
    );
    if !(1..=12).contains(&mo) || !(1..=31).contains(&d) || h > 23 || mi > 59 || se > 60 {
        return None;
    }
    let mut i = 19;
    let mut frac_ns = 0i64;
    if b.get(i) == Some(&b'.') {
        let start = i + 1;
        i = start;
        while i < b.len() && b[i].is_ascii_digit() {
            i += 1;
        }
        let digits = &t[start..i];
        if digits.is_empty() {
            return None;
        }
        let d9: String = digits
            .chars()
            .chain(std::iter::repeat('0'))
            .take(9)
            .collect();
        frac_ns = d9.parse().ok()?;
    }
    let offset_s = match &t[i..] {
        "Z" | "z" => 0,
        o if o.len() == 6 && (o.starts_with('+') || o.starts_with('-')) && &o[3..4] == ":" => {
            let sign = if o.starts_with('-') { -1 } else { 1 };
            sign * (o[1..3].parse::<i64>().ok()? * 3600 + o[4..6].parse::<i64>().ok()? * 60)
        }
        _ => return None,
    };
    // Days from the civil date (proleptic Gregorian), Howard Hinnant's algorithm.
    let (y2, m2) = if mo <= 2 {
        (y - 1, mo + 9)
    } else {
        (y, mo - 3)
    };
    let era = y2.div_euclid(400);
    let yoe = y2 - era * 400;
    let doy = (153 * m2 + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    let secs = days * 86_400 + h * 3600 + mi * 60 + se - offset_s;
    Some(secs * 1_000_000_000 + frac_ns)
}

/// The messages to read: log times from `start` to `end` (inclusive).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TimeWindow {
    /// First log time kept.
    pub start: Option<Bound>,
    /// Last log time kept.
    pub end: Option<Bound>,
}

/// How to read recordings.
#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// The messages to read (`--start`, `--end`).
    pub window: TimeWindow,
    /// Worker-position topic (MCAP/rosbag2).
    pub worker_topic: String,
    /// Its expected type.
    pub worker_type: PositionType,
    /// MCAP record length limit, bytes.
    pub record_length_limit: usize,
    /// CSV column layout.
    pub csv: CsvSpec,
    /// Whether a bag's data files may lie outside its directory.
    pub paths: super::untrusted::PathPolicy,
    /// The worker by message path (`sensor.worker`), replacing
    /// `worker_topic`: the selector, who is the worker, and the working
    /// positions `auto` looks at.
    pub worker: Option<(super::people::Source, super::people::Choice, Vec<[f64; 2]>)>,
    /// The cell frame and the floor plane (`sensor.cell_frame`, `sensor.floor_axes`).
    pub frames: super::people::Frames,
    /// Most elements an array of a message may have.
    pub max_array_len: usize,
    /// Directories of `.msg` definitions besides the shipped ones
    /// (`sensor.msg_paths`), for recordings that carry only type names.
    pub msg_paths: Vec<PathBuf>,
}

impl ReadOptions {
    /// Options from a checked cell.
    pub fn from_cell(cell: &crate::cell::Cell) -> Self {
        let s = &cell.params().sensor;
        Self {
            window: TimeWindow::default(),
            worker_topic: s.worker_topic.clone(),
            worker_type: s.worker_type,
            record_length_limit: s.record_length_limit_bytes as usize,
            csv: CsvSpec::default(),
            paths: super::untrusted::PathPolicy::default(),
            worker: s.worker.as_ref().and_then(|w| {
                // Checked with the cell: these parse.
                let mut source = super::people::Source::parse(w).ok()?;
                if let super::people::Source::Path(sel) = &mut source {
                    sel.person_id = match &s.person_id {
                        Some(p) => Some((p.clone(), super::msg::path::parse_relative(p).ok()?)),
                        None => None,
                    };
                    sel.person_id_divisor = s.person_id_divisor;
                }
                let choice = match s.person.as_deref() {
                    None | Some("auto") => super::people::Choice::Auto,
                    Some(id) => super::people::Choice::Id(id.to_string()),
                };
                let working = cell
                    .positions()
                    .iter()
                    .map(|p| [p.position.x, p.position.y])
                    .collect();
                Some((source, choice, working))
            }),
            frames: super::people::Frames {
                cell_frame: s.cell_frame.clone(),
                floor: crate::cell::floor_axes(&s.floor_axes).unwrap_or([0, 1]),
            },
            max_array_len: s.max_array_len as usize,
            msg_paths: s.msg_paths.clone(),
        }
    }

    /// The topic the worker is read from.
    pub fn topic(&self) -> &str {
        match &self.worker {
            Some((super::people::Source::Path(sel), _, _)) => &sel.worker.topic,
            Some((super::people::Source::Tf { .. }, _, _)) => "/tf",
            None => &self.worker_topic,
        }
    }
}

/// Determines the kind of a path.
pub fn kind_of(path: &Path) -> Result<Kind, RecordingError> {
    let md = std::fs::metadata(path).map_err(|source| RecordingError::Io {
        path: path.to_owned(),
        source,
    })?;
    if md.is_dir() {
        return Ok(Kind::Rosbag2);
    }
    match path.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("csv") => Ok(Kind::Csv),
        Some(e) if e.eq_ignore_ascii_case("bag") => Ok(Kind::Ros1Bag),
        Some(e) if e.eq_ignore_ascii_case("db3") => Ok(Kind::Db3),
        _ => Ok(Kind::Mcap),
    }
}

/// Per-file scan summaries and reader warnings.
type Scans = (Vec<(PathBuf, ScanSummary)>, Vec<String>);

/// Calls `visit` for every message of an MCAP file or rosbag2 directory.
/// Returns the per-file scan summaries and warnings (e.g. missing metadata).
fn for_each_message(
    path: &Path,
    kind: Kind,
    limit: usize,
    policy: super::untrusted::PathPolicy,
    visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<Scans, RecordingError> {
    for_each_message_in(path, kind, limit, policy, TimeWindow::default(), &[], visit)
}

/// [`for_each_message`] of the messages in `window` (relative bounds count
/// from the first message in file order).
fn for_each_message_in(
    path: &Path,
    kind: Kind,
    limit: usize,
    policy: super::untrusted::PathPolicy,
    window: TimeWindow,
    msg_paths: &[PathBuf],
    mut visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<Scans, RecordingError> {
    let mut origin: Option<u64> = None;
    let mut visit = move |ch: &ChannelInfo, log_ns: u64, data: &[u8]| {
        if window == TimeWindow::default() {
            return visit(ch, log_ns, data);
        }
        let o = *origin.get_or_insert(log_ns);
        let t = log_ns as i64;
        if window.start.is_some_and(|b| t < b.ns(o)) || window.end.is_some_and(|b| t > b.ns(o)) {
            return Ok(());
        }
        visit(ch, log_ns, data)
    };
    match kind {
        Kind::Mcap => {
            if std::fs::metadata(path)
                .map(|m| m.len() == 0)
                .unwrap_or(false)
            {
                return Err(RecordingError::Empty {
                    path: path.to_owned(),
                });
            }
            let s = rosbag2::scan_file(path, rosbag2::Compression::None, limit, visit)?;
            Ok((vec![(path.to_owned(), s)], Vec::new()))
        }
        Kind::Rosbag2 => {
            let bag = rosbag2::bag_files_with(path, policy)?;
            let mut warnings = bag.warnings;
            let lib = match bag.storage {
                rosbag2::Storage::Sqlite3 => Some(library(msg_paths)?),
                rosbag2::Storage::Mcap => None,
            };
            let mut out = Vec::new();
            for f in bag.files {
                if std::fs::metadata(&f).map(|m| m.len() == 0).unwrap_or(false) {
                    return Err(RecordingError::Empty { path: f });
                }
                let s = match &lib {
                    Some(lib) => {
                        let (s, w) =
                            rosbag2::scan_db3(&f, bag.compression, limit, lib, &mut visit)?;
                        warnings.extend(w);
                        s
                    }
                    None => rosbag2::scan_file(&f, bag.compression, limit, &mut visit)?,
                };
                out.push((f, s));
            }
            Ok((out, warnings))
        }
        Kind::Db3 => {
            let lib = library(msg_paths)?;
            let (s, w) = rosbag2::scan_db3(path, rosbag2::Compression::None, limit, &lib, visit)?;
            Ok((vec![(path.to_owned(), s)], w))
        }
        Kind::Ros1Bag => {
            let (s, w) = super::rosbag1::scan_file(path, limit, visit)?;
            Ok((vec![(path.to_owned(), s)], w))
        }
        Kind::Csv => Err(RecordingError::Unsupported {
            path: path.to_owned(),
            reason: "CSV has no topics".into(),
        }),
    }
}

/// The shipped message definitions and those under `msg_paths`.
fn library(msg_paths: &[PathBuf]) -> Result<super::msg::library::Library, RecordingError> {
    super::msg::library::Library::with_dirs(msg_paths)
        .map_err(|(path, source)| RecordingError::Io { path, source })
}

/// One topic of a recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopicInfo {
    /// Topic name.
    pub name: String,
    /// Message type.
    #[serde(rename = "type")]
    pub type_name: String,
    /// Message encoding.
    pub encoding: String,
    /// Messages.
    pub count: u64,
    /// Mean rate over the topic's span, Hz (0 with fewer than two messages).
    pub rate_hz: f64,
}

/// What `inspect` reports for one recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordingInfo {
    /// The path given.
    pub path: PathBuf,
    /// Its kind.
    pub kind: Kind,
    /// MCAP profile (empty for CSV).
    pub profile: String,
    /// Writer library (empty for CSV).
    pub library: String,
    /// Bytes read.
    pub bytes: u64,
    /// Topics in name order.
    pub topics: Vec<TopicInfo>,
    /// First to last message, s.
    pub duration_s: f64,
    /// First message, ns since the epoch (log time).
    pub start_ns: u64,
    /// Last message, ns since the epoch (log time).
    pub end_ns: u64,
    /// Worker samples found on the worker topic (after decoding).
    pub worker_samples: usize,
    /// Data-quality findings (truncation, worker-track quality).
    pub issues: Vec<Issue>,
}

impl RecordingInfo {
    /// Whether any finding is a warning (exit code 3).
    pub fn has_warnings(&self) -> bool {
        self.issues.iter().any(Issue::is_warning)
    }
}

/// The worker's raw samples from one recording.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkerTrack {
    /// The path given.
    pub path: PathBuf,
    /// Stamp of the first sample, ns (times are relative to it).
    pub origin_ns: i64,
    /// Samples in recorded order, times relative to `origin_ns`, s.
    pub samples: Vec<Sample>,
    /// Number of worker messages read.
    pub messages: usize,
    /// Findings of the reader itself (truncation, missing metadata).
    pub issues: Vec<Issue>,
    /// Times (relative to `origin_ns`, s, sorted) of worker-topic messages
    /// that did not contain the worker (lost tracking).
    pub losses: Vec<f64>,
}

impl WorkerTrack {
    /// Cleans and resamples the track onto the cell's grid (losses are
    /// tracking losses); the findings of both steps and of the reader.
    pub fn prepare(&self, dt_s: f64, max_gap_periods: f64) -> (track::Resampled, Vec<Issue>) {
        let (r, mut issues) =
            track::prepare_with_losses(&self.samples, &self.losses, dt_s, max_gap_periods);
        issues.extend(self.issues.iter().cloned());
        (r, issues)
    }
}

fn end_issues(scans: &[(PathBuf, ScanSummary)], warnings: Vec<String>) -> Vec<Issue> {
    let mut v: Vec<Issue> = warnings
        .into_iter()
        .map(|m| Issue {
            kind: IssueKind::Truncated,
            count: 1,
            first_t_s: None,
            message: m,
        })
        .collect();
    for (f, s) in scans {
        if let ScanEnd::Truncated { at_byte, reason } = &s.end {
            v.push(Issue {
                kind: IssueKind::Truncated,
                count: 1,
                first_t_s: None,
                message: format!(
                    "{}: truncated after {at_byte} bytes ({reason}); every complete message before the cut was kept",
                    f.display()
                ),
            });
        }
    }
    v
}

/// Both PointStamped and PoseStamped are accepted whatever `sensor.worker_type` says:
/// their layouts (CDR and ROS 1) share the header and position prefix that is decoded.
fn check_worker_channel(path: &Path, ch: &ChannelInfo) -> Result<PositionType, RecordingError> {
    let found = PositionType::from_ros_name(&ch.schema_name);
    match found {
        Some(t) if ch.message_encoding == "cdr" || ch.message_encoding == "ros1" => {
            if matches!(ch.schema_encoding.as_str(), "ros2msg" | "ros1msg")
                && !ch.schema_text.trim().is_empty()
            {
                let fields = ros2msg_fields(&ch.schema_text);
                let want: &[(&str, &str)] = match t {
                    PositionType::PointStamped => &[("Header", "header"), ("Point", "point")],
                    PositionType::PoseStamped => &[("Header", "header"), ("Pose", "pose")],
                };
                let same = fields.len() == want.len()
                    && fields.iter().zip(want).all(|((ft, fname), (wt, wname))| {
                        ft.rsplit('/').next() == Some(*wt) && fname == wname
                    });
                if !same {
                    return Err(RecordingError::SchemaMismatch {
                        path: path.to_owned(),
                        topic: ch.topic.clone(),
                        type_name: ch.schema_name.clone(),
                        detail: format!(
                            "has fields [{}], expected [{}]",
                            join_fields(fields.iter().map(|(a, b)| (a.as_str(), b.as_str()))),
                            join_fields(want.iter().copied())
                        ),
                    });
                }
            }
            Ok(t)
        }
        _ => Err(RecordingError::WrongType {
            path: path.to_owned(),
            topic: ch.topic.clone(),
            found: ch.schema_name.clone(),
            encoding: ch.message_encoding.clone(),
            expected: format!(
                "{} or {} with cdr or ros1 encoding",
                PositionType::PointStamped.ros_name(),
                PositionType::PoseStamped.ros_name()
            ),
        }),
    }
}

/// `type name; type name` for an error message.
fn join_fields<'a>(f: impl Iterator<Item = (&'a str, &'a str)>) -> String {
    f.map(|(a, b)| format!("{a} {b}"))
        .collect::<Vec<_>>()
        .join("; ")
}

/// The top-level fields (type, name) of a `ros2msg` definition: the text
/// before the first `===` separator, without comments, blank lines and
/// constants (`TYPE NAME=VALUE`).
fn ros2msg_fields(text: &str) -> Vec<(String, String)> {
    text.lines()
        .take_while(|l| !l.trim_start().starts_with("==="))
        .filter_map(|l| {
            let l = l.split('#').next().unwrap_or("").trim();
            let mut it = l.split_whitespace();
            let (ty, name) = (it.next()?, it.next()?);
            (!l.contains('=')).then(|| (ty.to_owned(), name.to_owned()))
        })
        .take(16)
        .collect()
}

/// Decodes a worker message's (stamp ns, x, y, z); errors name the file, topic and message.
fn decode_worker(
    path: &Path,
    ch: &ChannelInfo,
    index: usize,
    log_ns: u64,
    data: &[u8],
) -> Result<(i64, f64, f64, f64), RecordingError> {
    let d = if ch.message_encoding == "ros1" {
        cdr::decode_stamped_xy_ros1(data)
    } else {
        cdr::decode_stamped_xy(data)
    };
    d.map_err(|source| RecordingError::BadMessage {
        path: path.to_owned(),
        topic: ch.topic.clone(),
        index,
        log_time_ns: log_ns,
        source,
    })
}

/// Only ROS 2 recordings (or files without a profile) hold CDR messages; a
/// ROS 1 bag holds ROS 1 messages (its scans say profile `ros1`).
fn check_profile(kind: Kind, scans: &[(PathBuf, ScanSummary)]) -> Result<(), RecordingError> {
    if kind == Kind::Ros1Bag {
        return Ok(());
    }
    match scans
        .iter()
        .find(|(_, s)| !(s.profile == "ros2" || s.profile.is_empty()))
    {
        Some((f, s)) => Err(RecordingError::Profile {
            path: f.clone(),
            profile: s.profile.clone(),
        }),
        None => Ok(()),
    }
}

/// Reads the worker's position samples (header stamp; the log time where the
/// stamp is zero) from any supported recording.
pub fn read_worker(path: &Path, opts: &ReadOptions) -> Result<WorkerTrack, RecordingError> {
    let kind = kind_of(path)?;
    if kind == Kind::Csv {
        let (origin_ns, samples) = csv_track::read(path, &opts.csv)?;
        let messages = samples.len();
        return Ok(WorkerTrack {
            path: path.to_owned(),
            origin_ns,
            samples,
            messages,
            issues: Vec::new(),
            losses: Vec::new(),
        });
    }
    if let Some((source, choice, working)) = &opts.worker {
        return read_worker_path(path, opts, source, choice, working);
    }
    let mut raw: Vec<(i64, f64, f64)> = Vec::new();
    let mut found_topic = false;
    let mut topics: BTreeMap<String, ()> = BTreeMap::new();
    let mut checked: Option<u16> = None;
    let mut others: Vec<u16> = Vec::new();
    let (scans, warnings) = for_each_message_in(
        path,
        kind,
        opts.record_length_limit,
        opts.paths,
        opts.window,
        &opts.msg_paths,
        |ch, log_ns, data| {
            // Compare channel ids first; topic strings only once per channel.
            if checked != Some(ch.id) {
                if others.contains(&ch.id) {
                    return Ok(());
                }
                if ch.topic != opts.worker_topic {
                    topics.insert(ch.topic.clone(), ());
                    others.push(ch.id);
                    return Ok(());
                }
                check_worker_channel(path, ch)?;
                checked = Some(ch.id);
            }
            found_topic = true;
            let (stamp, x, y, _z) = decode_worker(path, ch, raw.len(), log_ns, data)?;
            let t = if stamp == 0 { log_ns as i64 } else { stamp };
            raw.push((t, x, y));
            Ok(())
        },
    )?;
    check_profile(kind, &scans)?;
    if !found_topic {
        return Err(topic_missing(path, &opts.worker_topic, topics.keys()));
    }
    let origin_ns = raw.first().map(|r| r.0).unwrap_or(0);
    let samples = raw
        .iter()
        .map(|&(t, x, y)| Sample {
            t_s: (t - origin_ns) as f64 * 1e-9,
            x,
            y,
        })
        .collect();
    Ok(WorkerTrack {
        path: path.to_owned(),
        origin_ns,
        messages: raw.len(),
        samples,
        issues: end_issues(&scans, warnings),
        losses: Vec::new(),
    })
}

/// The worker's topic is not in the recording: the error lists the topics it has.
fn topic_missing<'a>(
    path: &Path,
    topic: &str,
    have: impl Iterator<Item = &'a String>,
) -> RecordingError {
    let have: Vec<&str> = have.map(String::as_str).collect();
    RecordingError::TopicMissing {
        path: path.to_owned(),
        topic: topic.to_string(),
        available: if have.is_empty() {
            "(none)".into()
        } else {
            have.join(", ")
        },
    }
}

/// Every person the worker source names (`sensor.worker`), in the cell frame.
pub fn read_people(
    path: &Path,
    opts: &ReadOptions,
    source: &super::people::Source,
) -> Result<(super::people::People, Vec<Issue>, Vec<String>), RecordingError> {
    let kind = kind_of(path)?;
    let mut c =
        super::people::Collector::new(source.clone(), opts.frames.clone(), opts.max_array_len);
    let mut topics: BTreeMap<String, ()> = BTreeMap::new();
    let mut found = false;
    let (scans, warnings) = for_each_message_in(
        path,
        kind,
        opts.record_length_limit,
        opts.paths,
        opts.window,
        &opts.msg_paths,
        |ch, log_ns, data| {
            if ch.topic != c.topic() {
                topics.insert(ch.topic.clone(), ());
            } else {
                found = true;
            }
            if c.wants(&ch.topic) {
                c.visit(path, ch, log_ns, data)?;
            }
            Ok(())
        },
    )?;
    check_profile(kind, &scans)?;
    if !found {
        return Err(topic_missing(path, c.topic(), topics.keys()));
    }
    let people = c.finish(path)?;
    Ok((
        people,
        end_issues(&scans, warnings),
        topics.into_keys().collect(),
    ))
}

fn read_worker_path(
    path: &Path,
    opts: &ReadOptions,
    source: &super::people::Source,
    choice: &super::people::Choice,
    working: &[[f64; 2]],
) -> Result<WorkerTrack, RecordingError> {
    let (people, mut issues, _) = read_people(path, opts, source)?;
    let (t, note) = super::people::choose(&people, choice, working, path)?;
    if !note.is_empty() {
        issues.push(Issue {
            kind: IssueKind::Person,
            count: 1,
            first_t_s: None,
            message: note,
        });
    }
    let origin_ns = t.points.first().map(|p| p.t_ns()).unwrap_or(0);
    let rel = |ns: i64| (ns - origin_ns) as f64 * 1e-9;
    let samples = t
        .points
        .iter()
        .map(|p| Sample {
            t_s: rel(p.t_ns()),
            x: p.xyz[0],
            y: p.xyz[1],
        })
        .collect();
    let mut losses: Vec<f64> = t.lost_ns.iter().map(|&ns| rel(ns)).collect();
    losses.sort_by(f64::total_cmp);
    Ok(WorkerTrack {
        path: path.to_owned(),
        origin_ns,
        messages: people.messages,
        samples,
        issues,
        losses,
    })
}

/// Inspects a recording: topics, counts, rates, duration, and the quality of
/// the worker track when the worker topic is present (`dt_s`/`max_gap_periods`
/// from the cell).
pub fn inspect(
    path: &Path,
    opts: &ReadOptions,
    dt_s: f64,
    max_gap_periods: f64,
) -> Result<RecordingInfo, RecordingError> {
    let kind = kind_of(path)?;
    if kind == Kind::Csv {
        let w = read_worker(path, opts)?;
        let issues = track::quality(&w.samples, dt_s, max_gap_periods);
        let n = w.samples.len();
        let dur = match (w.samples.first(), w.samples.last()) {
            (Some(a), Some(b)) => b.t_s - a.t_s,
            _ => 0.0,
        };
        return Ok(RecordingInfo {
            path: path.to_owned(),
            kind,
            profile: String::new(),
            library: String::new(),
            bytes: std::fs::metadata(path).map(|m| m.len()).unwrap_or(0),
            topics: vec![TopicInfo {
                name: "csv".into(),
                type_name: "csv".into(),
                encoding: "csv".into(),
                count: n as u64,
                rate_hz: if dur > 0.0 { (n - 1) as f64 / dur } else { 0.0 },
            }],
            duration_s: dur,
            start_ns: w.origin_ns.max(0) as u64,
            end_ns: (w.origin_ns + (dur * 1e9) as i64).max(0) as u64,
            worker_samples: n,
            issues,
        });
    }
    struct T {
        type_name: String,
        encoding: String,
        count: u64,
        first: u64,
        last: u64,
    }
    // Per topic, in order of first message; `last` is the topic of the
    // previous message, so a run on one topic costs one compare a message.
    let mut stats: Vec<(String, T)> = Vec::new();
    let mut last = usize::MAX;
    let mut worker: Vec<Sample> = Vec::new();
    let mut worker_origin: Option<i64> = None;
    let mut bad_worker: Option<RecordingError> = None;
    let mut checked: Option<u16> = None;
    let (scans, warnings) = for_each_message_in(
        path,
        kind,
        opts.record_length_limit,
        opts.paths,
        opts.window,
        &opts.msg_paths,
        |ch, log_ns, data| {
            if stats.get(last).is_none_or(|(t, _)| *t != ch.topic) {
                last = match stats.iter().position(|(t, _)| *t == ch.topic) {
                    Some(i) => i,
                    None => {
                        stats.push((
                            ch.topic.clone(),
                            T {
                                type_name: ch.schema_name.clone(),
                                encoding: ch.message_encoding.clone(),
                                count: 0,
                                first: log_ns,
                                last: log_ns,
                            },
                        ));
                        stats.len() - 1
                    }
                };
            }
            let e = &mut stats[last].1;
            e.count += 1;
            e.first = e.first.min(log_ns);
            e.last = e.last.max(log_ns);
            if opts.worker.is_none() && ch.topic == opts.worker_topic && bad_worker.is_none() {
                // The channel's type and schema are checked once, not per message.
                if checked != Some(ch.id) {
                    if let Err(err) = check_worker_channel(path, ch) {
                        bad_worker = Some(err);
                        return Ok(());
                    }
                    checked = Some(ch.id);
                }
                match decode_worker(path, ch, worker.len(), log_ns, data) {
                    Ok((stamp, x, y, _)) => {
                        let t = if stamp == 0 { log_ns as i64 } else { stamp };
                        let o = *worker_origin.get_or_insert(t);
                        worker.push(Sample {
                            t_s: (t - o) as f64 * 1e-9,
                            x,
                            y,
                        });
                    }
                    Err(e) => bad_worker = Some(e),
                }
            }
            Ok(())
        },
    )?;
    check_profile(kind, &scans)?;
    if let Some(e) = bad_worker {
        return Err(e);
    }
    let mut issues = end_issues(&scans, warnings);
    if !worker.is_empty() {
        issues.extend(track::quality(&worker, dt_s, max_gap_periods));
    }
    // The worker by message path: its person, losses and quality.
    let mut path_samples = 0;
    let topics: BTreeMap<String, T> = stats.into_iter().collect();
    if opts.worker.is_some() && topics.contains_key(opts.topic()) {
        let w = read_worker(path, opts)?;
        path_samples = w.samples.len();
        let (_, q) = w.prepare(dt_s, max_gap_periods);
        issues.extend(q.into_iter().filter(|i| i.kind != IssueKind::Truncated));
    }
    let start_ns = topics.values().map(|t| t.first).min().unwrap_or(0);
    let end_ns = topics.values().map(|t| t.last).max().unwrap_or(0);
    let (profile, library) = scans
        .first()
        .map(|(_, s)| (s.profile.clone(), s.library.clone()))
        .unwrap_or_default();
    Ok(RecordingInfo {
        path: path.to_owned(),
        kind,
        profile,
        library,
        bytes: scans.iter().map(|(_, s)| s.bytes).sum(),
        topics: topics
            .into_iter()
            .map(|(name, t)| {
                let span = (t.last - t.first) as f64 * 1e-9;
                TopicInfo {
                    name,
                    type_name: t.type_name,
                    encoding: t.encoding,
                    count: t.count,
                    rate_hz: if t.count > 1 && span > 0.0 {
                        (t.count - 1) as f64 / span
                    } else {
                        0.0
                    },
                }
            })
            .collect(),
        duration_s: (end_ns - start_ns) as f64 * 1e-9,
        start_ns,
        end_ns,
        worker_samples: worker.len() + path_samples,
        issues,
    })
}

/// One worker-topic message as recorded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkerMessage {
    /// MCAP log time, ns.
    pub log_time_ns: u64,
    /// Header stamp, ns.
    pub stamp_ns: i64,
    /// Position, m.
    pub xyz: [f64; 3],
}

/// Every worker-topic message as recorded, for
/// `inspect --samples` and interoperability checks.
pub fn worker_messages(
    path: &Path,
    opts: &ReadOptions,
) -> Result<Vec<WorkerMessage>, RecordingError> {
    let kind = kind_of(path)?;
    let mut out = Vec::new();
    let mut checked: Option<u16> = None;
    for_each_message_in(
        path,
        kind,
        opts.record_length_limit,
        opts.paths,
        opts.window,
        &opts.msg_paths,
        |ch, log_ns, data| {
            if ch.topic != opts.worker_topic {
                return Ok(());
            }
            if checked != Some(ch.id) {
                check_worker_channel(path, ch)?;
                checked = Some(ch.id);
            }
            let (stamp, x, y, z) = decode_worker(path, ch, out.len(), log_ns, data)?;
            out.push(WorkerMessage {
                log_time_ns: log_ns,
                stamp_ns: stamp,
                xyz: [x, y, z],
            });
            Ok(())
        },
    )?;
    Ok(out)
}

/// Every message of a topic with its decoded value, for tests and tools:
/// calls `visit(channel, log_time_ns, payload)` on each.
pub fn for_each_topic_message(
    path: &Path,
    limit: usize,
    mut visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<Vec<Issue>, RecordingError> {
    let kind = kind_of(path)?;
    let (scans, warnings) = for_each_message(path, kind, limit, Default::default(), &mut visit)?;
    Ok(end_issues(&scans, warnings))
}

/// Every message of any supported recording in the options' window, in
/// file order: `visit(channel, log_time_ns, payload)`. Returns the reader's
/// findings (truncation, missing index or metadata).
pub fn scan(
    path: &Path,
    opts: &ReadOptions,
    visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<Vec<Issue>, RecordingError> {
    let kind = kind_of(path)?;
    let (scans, warnings) = for_each_message_in(
        path,
        kind,
        opts.record_length_limit,
        opts.paths,
        opts.window,
        &opts.msg_paths,
        visit,
    )?;
    check_profile(kind, &scans)?;
    Ok(end_issues(&scans, warnings))
}

/// Every channel of an MCAP file or rosbag2 directory (one pass), in the
/// order their first message appears.
pub fn channels(path: &Path, opts: &ReadOptions) -> Result<Vec<ChannelInfo>, RecordingError> {
    let kind = kind_of(path)?;
    let mut out: Vec<ChannelInfo> = Vec::new();
    for_each_message_in(
        path,
        kind,
        opts.record_length_limit,
        opts.paths,
        opts.window,
        &opts.msg_paths,
        |ch, _, _| {
            if !out.iter().any(|c| c.id == ch.id && c.topic == ch.topic) {
                out.push(ch.clone());
            }
            Ok(())
        },
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Worked by hand: 2026-01-05T09:00:00Z is 1_767_603_600 s after the
    /// epoch (the shipped dataset's first log time).
    #[test]
    fn rfc3339_times_by_hand() {
        let t0 = 1_767_603_600_000_000_000i64;
        assert_eq!(rfc3339_ns("2026-01-05T09:00:00Z"), Some(t0));
        assert_eq!(rfc3339_ns("2026-01-05T10:00:00+01:00"), Some(t0));
        assert_eq!(rfc3339_ns("2026-01-05T08:30:00-00:30"), Some(t0));
        assert_eq!(
            rfc3339_ns("2026-01-05T09:00:00.25Z"),
            Some(t0 + 250_000_000)
        );
        assert_eq!(rfc3339_ns("1970-01-01T00:00:00Z"), Some(0));
        assert_eq!(
            rfc3339_ns("2000-03-01T00:00:00Z"),
            Some(951_868_800_000_000_000)
        );
        for bad in [
            "2026-01-05",
            "2026-13-05T09:00:00Z",
            "2026-01-05T09:00:00",
            "2026-01-05T09:00:00.Z",
        ] {
            assert_eq!(rfc3339_ns(bad), None, "{bad}");
        }
        assert_eq!(Bound::parse("12.5"), Ok(Bound::FromStart(12.5)));
        assert!(Bound::parse("-1").is_err());
        assert_eq!(
            Bound::parse("1970-01-01T00:00:01Z"),
            Ok(Bound::At(1_000_000_000))
        );
    }
}
