//! People in a recording, by message path: every position the worker path
//! yields on its topic, split into one track per person by the person-id
//! path, and the choice of which track is the worker.
//!
//! A message that lacks a person (an empty array, or the person missing
//! from it) is a loss in that person's track: the track keeps the time, and
//! cleaning marks a tracking loss there however short, so it is never
//! interpolated across. Without a person-id path a message must hold at
//! most one position; with one, several positions of one person in a
//! message (the joints of a skeleton, ids body*100 + joint with a divisor of
//! 100) are averaged into one.

use super::mcap_scan::ChannelInfo;
use super::msg::decode::Wire;
use super::msg::path::{MessagePath, PersonId};
use super::msg::{Extract, Positions, Selector};
use super::tf::{Buffer, TfDecoder};
use super::RecordingError;
use std::collections::BTreeMap;
use std::path::Path;

/// One position of a person.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Log time, ns.
    pub log_ns: u64,
    /// Header stamp, ns (None without a header, or a zero stamp).
    pub stamp_ns: Option<i64>,
    /// Position, m: in the cell frame when one is configured, else as
    /// recorded; x, y on the floor plane and z the third axis.
    pub xyz: [f64; 3],
}

impl Point {
    /// The time the position was measured: the stamp, else the log time.
    pub fn t_ns(&self) -> i64 {
        self.stamp_ns.unwrap_or(self.log_ns as i64)
    }
}

/// One person's positions.
#[derive(Debug, Clone, PartialEq)]
pub struct PersonTrack {
    /// The id (None without a person-id path).
    pub id: Option<PersonId>,
    /// Positions in recorded order.
    pub points: Vec<Point>,
    /// Times (stamp else log time, ns) of the topic's messages between the
    /// person's first and last position that did not contain the person.
    pub lost_ns: Vec<i64>,
}

/// Everyone the worker source names.
#[derive(Debug, Clone, PartialEq)]
pub struct People {
    /// The source as written (a message path, or `tf:<pattern>`).
    pub source: String,
    /// The topic read.
    pub topic: String,
    /// The topic's message type.
    pub type_name: String,
    /// Messages on the topic (with a matching frame, for TF people).
    pub messages: usize,
    /// Positions whose id path gave no id (skipped).
    pub without_id: usize,
    /// One per person, by id.
    pub tracks: Vec<PersonTrack>,
}

/// Where the people are.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// A message path with an optional person-id path.
    Path(Selector),
    /// TF frames named `<prefix><id><suffix>` (ROS4HRI `body_<id>`): each
    /// frame's origin is a person's position.
    Tf {
        /// Text before the id.
        prefix: String,
        /// Text after the id.
        suffix: String,
    },
}

impl Source {
    /// `tf:body_*` (a TF frame pattern whose `*` is the person id), else a message path.
    pub fn parse(text: &str) -> Result<Self, String> {
        if let Some(p) = text.strip_prefix("tf:") {
            let (prefix, suffix) = p
                .split_once('*')
                .filter(|(a, b)| !(b.contains('*') || a.is_empty() && b.is_empty()))
                .ok_or_else(|| format!("{text:?}: a TF source is tf:<frame pattern> with one `*` for the person id, e.g. tf:body_*"))?;
            return Ok(Self::Tf {
                prefix: prefix.trim_start_matches('/').to_string(),
                suffix: suffix.to_string(),
            });
        }
        Ok(Self::Path(Selector {
            worker: MessagePath::parse(text).map_err(|e| e.to_string())?,
            person_id: None,
            person_id_divisor: None,
        }))
    }

    fn topic(&self) -> &str {
        match self {
            Self::Path(s) => &s.worker.topic,
            Self::Tf { .. } => "/tf",
        }
    }
}

/// The frame positions are reported in, and the floor plane.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frames {
    /// The cell frame: positions in other frames are transformed into it
    /// through `/tf` and `/tf_static` (None: positions as recorded).
    pub cell_frame: Option<String>,
    /// The two axes of the floor plane (0 x, 1 y, 2 z) that become x and y.
    pub floor: [usize; 2],
}

impl Default for Frames {
    fn default() -> Self {
        Self {
            cell_frame: None,
            floor: [0, 1],
        }
    }
}

/// One person's positions while collecting: each with the index of its
/// message, how many positions of that message were averaged into it, and
/// its frame (an index into the collector's frame names).
#[derive(Debug, Default)]
struct Acc {
    points: Vec<Point>,
    message: Vec<usize>,
    count: Vec<u32>,
    frame: Vec<u32>,
}

/// TF topics.
fn is_tf(topic: &str) -> bool {
    topic == "/tf" || topic == "/tf_static"
}

/// Collects people from one recording's messages.
#[derive(Debug)]
pub struct Collector {
    source: Source,
    frames: Frames,
    max_array: usize,
    /// (channel id, extractor) of the channels seen on the topic.
    channels: Vec<(u16, Extract)>,
    tf_channels: Vec<(u16, TfDecoder)>,
    buf: Positions,
    type_name: String,
    /// Per message of the topic: its time.
    times: Vec<i64>,
    tracks: BTreeMap<Option<PersonId>, Acc>,
    frame_names: Vec<String>,
    tf: Buffer,
    without_id: usize,
}

/// The index of frame `f` (without a leading '/') in `names`, added when new.
fn frame_ix(names: &mut Vec<String>, f: &str) -> u32 {
    let f = f.trim_start_matches('/');
    match names.iter().position(|n| n == f) {
        Some(i) => i as u32,
        None => {
            names.push(f.to_string());
            (names.len() - 1) as u32
        }
    }
}

/// Dynamic transforms are used up to this far outside their samples.
pub const TF_TOLERANCE_NS: i64 = 200_000_000;

impl Collector {
    /// A collector for `source` with arrays up to `max_array` elements.
    pub fn new(source: Source, frames: Frames, max_array: usize) -> Self {
        Self {
            source,
            frames,
            max_array,
            channels: Vec::new(),
            tf_channels: Vec::new(),
            buf: Positions::default(),
            type_name: String::new(),
            times: Vec::new(),
            tracks: BTreeMap::new(),
            frame_names: Vec::new(),
            tf: Buffer::new(TF_TOLERANCE_NS),
            without_id: 0,
        }
    }

    /// The topic the people are on.
    pub fn topic(&self) -> &str {
        self.source.topic()
    }

    /// Whether the collector reads `topic` (the people's, or TF).
    pub fn wants(&self, topic: &str) -> bool {
        topic == self.topic() || is_tf(topic)
    }

    fn push(&mut self, id: Option<PersonId>, index: usize, p: Point, frame: u32) {
        let t = self.tracks.entry(id).or_default();
        // One position per person and message: several (the joints of a
        // skeleton) are averaged.
        if t.message.last() == Some(&index) {
            let (q, n) = (
                t.points.last_mut().expect("same message"),
                t.count.last_mut().expect("count"),
            );
            *n += 1;
            for (a, b) in q.xyz.iter_mut().zip(p.xyz) {
                *a += (b - *a) / f64::from(*n);
            }
        } else {
            t.points.push(p);
            t.message.push(index);
            t.count.push(1);
            t.frame.push(frame);
        }
    }

    fn tf_message(
        &mut self,
        path: &Path,
        ch: &ChannelInfo,
        log_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let k = match self.tf_channels.iter().position(|(id, _)| *id == ch.id) {
            Some(k) => k,
            None => {
                let d = TfDecoder::new(&ch.schema_name, &ch.schema_text, wire_of(path, ch)?)
                    .map_err(|e| RecordingError::Channel {
                        path: path.to_owned(),
                        topic: ch.topic.clone(),
                        type_name: ch.schema_name.clone(),
                        source: Box::new(e.into()),
                    })?;
                self.tf_channels.push((ch.id, d));
                self.tf_channels.len() - 1
            }
        };
        let tfs =
            self.tf_channels[k]
                .1
                .decode(data)
                .map_err(|source| RecordingError::BadDynamic {
                    path: path.to_owned(),
                    topic: ch.topic.clone(),
                    index: 0,
                    log_time_ns: log_ns,
                    source: Box::new(source),
                })?;
        let is_static = ch.topic == "/tf_static";
        let mut matched = Vec::new();
        for it in tfs {
            let (parent, child, tf) = (&it.parent, &it.child, it.tf);
            // A zero stamp means "now" (tf2: latest): the log time.
            let stamp = if it.stamp_ns == 0 {
                log_ns as i64
            } else {
                it.stamp_ns
            };
            self.tf.add(parent, child, stamp, tf, is_static);
            if let (Source::Tf { prefix, suffix }, false) = (&self.source, is_static) {
                let c = child.trim_start_matches('/');
                if let Some(id) = c
                    .strip_prefix(prefix.as_str())
                    .and_then(|r| r.strip_suffix(suffix.as_str()))
                {
                    if !id.is_empty() {
                        matched.push((id.to_string(), c.to_string(), stamp));
                    }
                }
            }
        }
        if !matched.is_empty() {
            self.type_name = ch.schema_name.clone();
            let index = self.times.len();
            self.times.push(matched[0].2);
            for (id, child, stamp) in matched {
                let f = frame_ix(&mut self.frame_names, &child);
                let p = Point {
                    log_ns,
                    stamp_ns: Some(stamp).filter(|s| *s != 0),
                    // The frame's origin, placed at finish().
                    xyz: [0.0; 3],
                };
                self.push(Some(PersonId::Text(id)), index, p, f);
            }
        }
        Ok(())
    }

    /// One message of a topic [`Collector::wants`].
    pub fn visit(
        &mut self,
        path: &Path,
        ch: &ChannelInfo,
        log_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        if is_tf(&ch.topic) {
            self.tf_message(path, ch, log_ns, data)?;
            if ch.topic != self.topic() || matches!(self.source, Source::Tf { .. }) {
                return Ok(());
            }
        }
        let Source::Path(sel) = &self.source else {
            return Ok(());
        };
        let k = match self.channels.iter().position(|(id, _)| *id == ch.id) {
            Some(k) => k,
            None => {
                let x = Extract::new(
                    &ch.schema_name,
                    &ch.schema_text,
                    wire_of(path, ch)?,
                    sel,
                    self.max_array,
                )
                .map_err(|source| RecordingError::Channel {
                    path: path.to_owned(),
                    topic: ch.topic.clone(),
                    type_name: ch.schema_name.clone(),
                    source: Box::new(source),
                })?;
                self.type_name = ch.schema_name.clone();
                self.channels.push((ch.id, x));
                self.channels.len() - 1
            }
        };
        let index = self.times.len();
        self.channels[k]
            .1
            .extract(data, &mut self.buf)
            .map_err(|source| RecordingError::BadDynamic {
                path: path.to_owned(),
                topic: ch.topic.clone(),
                index,
                log_time_ns: log_ns,
                source: Box::new(source),
            })?;
        let stamp = self.buf.stamp_ns.filter(|s| *s != 0);
        self.times.push(stamp.unwrap_or(log_ns as i64));
        self.without_id += self.buf.without_id;
        if sel.person_id.is_none() && self.buf.items.len() > 1 {
            return Err(RecordingError::Person {
                path: path.to_owned(),
                reason: format!(
                    "message {index} on {:?} (log time {log_ns} ns) has {} positions at {}; name the person with --person-id (sensor.person_id) or select one with [i] or a {{field==value}} filter",
                    ch.topic,
                    self.buf.items.len(),
                    sel.worker
                ),
            });
        }
        let f = frame_ix(
            &mut self.frame_names,
            self.buf.frame_id.as_deref().unwrap_or_default(),
        );
        let mut items = std::mem::take(&mut self.buf.items);
        for (id, xyz) in items.drain(..) {
            self.push(
                id,
                index,
                Point {
                    log_ns,
                    stamp_ns: stamp,
                    xyz,
                },
                f,
            );
        }
        self.buf.items = items;
        Ok(())
    }

    /// The people seen, in the cell frame, with their losses; a missing
    /// transform is an error naming both frames and the frames recorded.
    pub fn finish(self, path: &Path) -> Result<People, RecordingError> {
        let times = self.times;
        let tf_source = matches!(self.source, Source::Tf { .. });
        let mut tracks = Vec::with_capacity(self.tracks.len());
        for (id, acc) in self.tracks {
            // TF people share /tf with every other frame (and may come one
            // body per message): their losses are the gaps in time only.
            let mut lost_ns = Vec::new();
            if !tf_source {
                for w in acc.message.windows(2) {
                    lost_ns.extend(times[w[0] + 1..w[1]].iter().copied());
                }
            }
            let mut points = acc.points;
            for (p, &f) in points.iter_mut().zip(&acc.frame) {
                let frame = &self.frame_names[f as usize];
                // Without a cell frame: as recorded (a TF person in its
                // parent's frame).
                let xyz = match self.frames.cell_frame.as_deref() {
                    Some(c) if !frame.is_empty() && frame != c.trim_start_matches('/') => {
                        let tf = self.tf.lookup(c, frame, p.t_ns()).map_err(|e| RecordingError::Person {
                            path: path.to_owned(),
                            reason: format!("positions in frame {frame:?} cannot be put in the cell frame {c:?} (sensor.cell_frame): {e}"),
                        })?;
                        tf.apply(p.xyz)
                    }
                    _ if tf_source => {
                        let parent = self.tf.parent(frame).unwrap_or_default();
                        self.tf
                            .lookup(&parent, frame, p.t_ns())
                            .map(|t| t.apply(p.xyz))
                            .map_err(|e| RecordingError::Person {
                                path: path.to_owned(),
                                reason: e.to_string(),
                            })?
                    }
                    _ => p.xyz,
                };
                let [a, b] = self.frames.floor;
                let c = 3 - a - b;
                p.xyz = [xyz[a], xyz[b], xyz[c]];
            }
            tracks.push(PersonTrack {
                id,
                points,
                lost_ns,
            });
        }
        let source = match &self.source {
            Source::Path(s) => s.worker.to_string(),
            Source::Tf { prefix, suffix } => format!("tf:{prefix}*{suffix}"),
        };
        Ok(People {
            source,
            topic: self.source.topic().to_string(),
            type_name: self.type_name,
            messages: times.len(),
            without_id: self.without_id,
            tracks,
        })
    }
}

/// The wire format of a channel's message encoding (`cdr` or `ros1`).
pub fn wire_of(path: &Path, ch: &ChannelInfo) -> Result<Wire, RecordingError> {
    match ch.message_encoding.as_str() {
        "cdr" => Ok(Wire::Cdr),
        "ros1" => Ok(Wire::Ros1),
        other => Err(RecordingError::WrongType {
            path: path.to_owned(),
            topic: ch.topic.clone(),
            found: ch.schema_name.clone(),
            encoding: other.to_string(),
            expected: "a cdr (ROS 2) or ros1 message encoding".into(),
        }),
    }
}

/// Who the worker is among several people.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Choice {
    /// The track that spends most time at the working positions.
    Auto,
    /// The person with this id (as printed).
    Id(String),
}

/// A person counts as at a working position within this distance of it, m.
pub const AT_POSITION_M: f64 = 0.6;

/// The worker's track and a note saying how it was chosen.
pub fn choose<'p>(
    people: &'p People,
    choice: &Choice,
    working: &[[f64; 2]],
    path: &Path,
) -> Result<(&'p PersonTrack, String), RecordingError> {
    let ids = || {
        people
            .tracks
            .iter()
            .map(|t| t.id.as_ref().map_or("-".into(), ToString::to_string))
            .collect::<Vec<_>>()
            .join(", ")
    };
    if people.tracks.is_empty() {
        return Err(RecordingError::Person {
            path: path.to_owned(),
            reason: format!(
                "{} yields no position in the {} message(s) of {}",
                people.source, people.messages, people.topic
            ),
        });
    }
    if people.tracks.len() == 1 && people.tracks[0].id.is_none() {
        if let Choice::Id(want) = choice {
            return Err(RecordingError::Person {
                path: path.to_owned(),
                reason: format!(
                    "--person {want}: {} has no person ids (give --person-id)",
                    people.source
                ),
            });
        }
        return Ok((&people.tracks[0], String::new()));
    }
    match choice {
        Choice::Id(want) => people
            .tracks
            .iter()
            .find(|t| t.id.as_ref().is_some_and(|i| i.to_string() == *want))
            .map(|t| {
                let n = people.tracks.len();
                (
                    t,
                    format!(
                        "worker: person {want} of {n} ({} positions)",
                        t.points.len()
                    ),
                )
            })
            .ok_or_else(|| RecordingError::Person {
                path: path.to_owned(),
                reason: format!(
                    "no person {want:?} at {}; persons seen: {}",
                    people.source,
                    ids()
                ),
            }),
        Choice::Auto => {
            let at = |t: &PersonTrack| {
                t.points
                    .iter()
                    .filter(|p| {
                        working
                            .iter()
                            .any(|w| (p.xyz[0] - w[0]).hypot(p.xyz[1] - w[1]) <= AT_POSITION_M)
                    })
                    .count()
            };
            // Ties go to the first track (in id order).
            let best = people
                .tracks
                .iter()
                .rev()
                .max_by_key(|t| (at(t), t.points.len()))
                .expect("non-empty");
            Ok((
                best,
                format!(
                    "worker: person {} of {} ({}), chosen as the one with most positions within {AT_POSITION_M} m of a working position ({} of {})",
                    best.id.as_ref().map_or("-".into(), ToString::to_string),
                    people.tracks.len(),
                    ids(),
                    at(best),
                    best.points.len()
                ),
            ))
        }
    }
}
