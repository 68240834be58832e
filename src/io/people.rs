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
    /// Position, m, in the message's frame.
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

/// Everyone on the worker path's topic.
#[derive(Debug, Clone, PartialEq)]
pub struct People {
    /// The path.
    pub path: MessagePath,
    /// The topic's message type.
    pub type_name: String,
    /// Messages on the topic.
    pub messages: usize,
    /// Positions whose id path gave no id (skipped).
    pub without_id: usize,
    /// One per person, by id.
    pub tracks: Vec<PersonTrack>,
}

/// One person's positions while collecting: each with the index of its
/// message and how many positions of that message were averaged into it.
type Acc = (Vec<Point>, Vec<usize>, Vec<u32>);

/// Collects people from one topic's messages.
#[derive(Debug)]
pub struct Collector {
    sel: Selector,
    max_array: usize,
    /// (channel id, extractor) of the channels seen on the topic.
    channels: Vec<(u16, Extract)>,
    buf: Positions,
    type_name: String,
    /// Per message: its time and the persons it held.
    times: Vec<i64>,
    tracks: BTreeMap<Option<PersonId>, Acc>,
    without_id: usize,
}

impl Collector {
    /// A collector for `sel` with arrays up to `max_array` elements.
    pub fn new(sel: Selector, max_array: usize) -> Self {
        Self {
            sel,
            max_array,
            channels: Vec::new(),
            buf: Positions::default(),
            type_name: String::new(),
            times: Vec::new(),
            tracks: BTreeMap::new(),
            without_id: 0,
        }
    }

    /// The topic it reads.
    pub fn topic(&self) -> &str {
        &self.sel.worker.topic
    }

    /// One message of the topic.
    pub fn visit(
        &mut self,
        path: &Path,
        ch: &ChannelInfo,
        log_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let k = match self.channels.iter().position(|(id, _)| *id == ch.id) {
            Some(k) => k,
            None => {
                let wire = match ch.message_encoding.as_str() {
                    "cdr" => Wire::Cdr,
                    "ros1" => Wire::Ros1,
                    other => {
                        return Err(RecordingError::WrongType {
                            path: path.to_owned(),
                            topic: ch.topic.clone(),
                            found: ch.schema_name.clone(),
                            encoding: other.to_string(),
                            expected: "a cdr (ROS 2) or ros1 message encoding".into(),
                        })
                    }
                };
                let x = Extract::new(
                    &ch.schema_name,
                    &ch.schema_text,
                    wire,
                    &self.sel,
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
        if self.sel.person_id.is_none() && self.buf.items.len() > 1 {
            return Err(RecordingError::Person {
                path: path.to_owned(),
                reason: format!(
                    "message {index} on {:?} (log time {log_ns} ns) has {} positions at {}; name the person with --person-id (sensor.person_id) or select one with [i] or a {{field==value}} filter",
                    ch.topic,
                    self.buf.items.len(),
                    self.sel.worker
                ),
            });
        }
        for (id, xyz) in self.buf.items.drain(..) {
            let t = self.tracks.entry(id).or_default();
            // One position per person and message: several (the joints of
            // a skeleton) are averaged.
            if t.1.last() == Some(&index) {
                let (p, n) = (
                    t.0.last_mut().expect("same message"),
                    t.2.last_mut().expect("count"),
                );
                *n += 1;
                for (a, b) in p.xyz.iter_mut().zip(xyz) {
                    *a += (b - *a) / f64::from(*n);
                }
            } else {
                t.0.push(Point {
                    log_ns,
                    stamp_ns: stamp,
                    xyz,
                });
                t.1.push(index);
                t.2.push(1);
            }
        }
        Ok(())
    }

    /// The people seen, with their losses.
    pub fn finish(self) -> People {
        let times = self.times;
        let tracks = self
            .tracks
            .into_iter()
            .map(|(id, (points, ix, _))| {
                let mut lost_ns = Vec::new();
                for w in ix.windows(2) {
                    lost_ns.extend(times[w[0] + 1..w[1]].iter().copied());
                }
                PersonTrack {
                    id,
                    points,
                    lost_ns,
                }
            })
            .collect();
        People {
            path: self.sel.worker,
            type_name: self.type_name,
            messages: times.len(),
            without_id: self.without_id,
            tracks,
        }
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
                people.path, people.messages, people.path.topic
            ),
        });
    }
    if people.tracks.len() == 1 && people.tracks[0].id.is_none() {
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
                    people.path,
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
            let best = people
                .tracks
                .iter()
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
