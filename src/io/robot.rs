//! The recorded robot: `sensor_msgs/JointState` messages decoded from the
//! recording's own schema (CDR or ROS 1), the cell's two joints picked by
//! name (`[arm] joint_names`), timed by header stamp (the log time where a
//! stamp is zero). Velocities are kept when every message has them for
//! both joints; otherwise the audit differentiates the positions.

use super::msg::decode::{Decoder, Need, Value};
use super::msg::schema::Schema;
use super::recording::{self, ReadOptions};
use super::RecordingError;
use crate::audit::Joints;
use crate::track::Issue;
use std::path::Path;

/// The robot's joints as recorded, and what the reader noticed.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotTrack {
    /// The joint samples, in stamp order.
    pub joints: Joints,
    /// JointState messages read.
    pub messages: usize,
    /// Stamp minus log time, median over the messages, ns.
    pub median_skew_ns: i64,
    /// Largest |stamp - log time|, ns.
    pub max_skew_ns: i64,
    /// Truncation and reader findings.
    pub issues: Vec<Issue>,
}

/// The decoded fields of one channel's JointState layout.
struct Layout {
    decoder: Decoder,
    stamp: Option<(usize, usize)>,
    name: usize,
    position: usize,
    velocity: Option<usize>,
}

fn layout(
    path: &Path,
    ch: &super::mcap_scan::ChannelInfo,
    max_array: usize,
) -> Result<Layout, RecordingError> {
    let wire = super::people::wire_of(path, ch)?;
    let channel_err = |source| RecordingError::Channel {
        path: path.to_owned(),
        topic: ch.topic.clone(),
        type_name: ch.schema_name.clone(),
        source,
    };
    let s = Schema::parse_dialect(&ch.schema_name, &ch.schema_text, wire.dialect())
        .map_err(|e| channel_err(Box::new(e.into())))?;
    let mut need = Need::all(&s);
    let stamp = super::msg::header_stamp(&s, &mut need);
    let field = |n: &str| s.root().field(n).map(|(i, _)| i);
    let (Some(name), Some(position)) = (field("name"), field("position")) else {
        return Err(RecordingError::WrongType {
            path: path.to_owned(),
            topic: ch.topic.clone(),
            found: ch.schema_name.clone(),
            encoding: ch.message_encoding.clone(),
            expected: format!(
                "sensor_msgs/msg/JointState (name and position fields; this type has {})",
                s.root().field_names()
            ),
        });
    };
    let velocity = field("velocity");
    Ok(Layout {
        decoder: Decoder::new(s, need, wire, max_array),
        stamp,
        name,
        position,
        velocity,
    })
}

/// Reads the robot's joints from `topic`, the joints named `names`
/// (shoulder, elbow).
pub fn read_joints(
    path: &Path,
    opts: &ReadOptions,
    topic: &str,
    names: &[String; 2],
) -> Result<RobotTrack, RecordingError> {
    let mut lay: Option<(u16, Layout)> = None;
    let mut ix: Option<[usize; 2]> = None;
    let mut samples: Vec<(i64, [f64; 2], Option<[f64; 2]>)> = Vec::new();
    let mut skews: Vec<i64> = Vec::new();
    let mut topics: Vec<String> = Vec::new();
    let mut messages = 0usize;
    let mut tree = Value::Skipped;
    let issues = recording::scan(path, opts, |ch, log_ns, data| {
        if ch.topic != topic {
            if !topics.contains(&ch.topic) {
                topics.push(ch.topic.clone());
            }
            return Ok(());
        }
        if lay.as_ref().is_none_or(|(id, _)| *id != ch.id) {
            lay = Some((ch.id, layout(path, ch, opts.max_array_len)?));
        }
        let Some((_, l)) = lay.as_ref() else {
            return Ok(());
        };
        let bad = |reason: String| RecordingError::Person {
            path: path.to_owned(),
            reason: format!("{topic}: message {messages} (log time {log_ns} ns): {reason}"),
        };
        // Decoded into the tree of the message before (its vectors and
        // strings reused): no allocation per message.
        l.decoder
            .decode_into(data, &mut tree)
            .map_err(|source| RecordingError::BadDynamic {
                path: path.to_owned(),
                topic: topic.to_string(),
                index: messages,
                log_time_ns: log_ns,
                source: Box::new(source),
            })?;
        let v = &tree;
        let Value::Msg(f) = v else {
            return Ok(());
        };
        // The elements of an array field (empty when absent): names are
        // strings, positions and velocities numbers, all of one kind.
        let array = |i: usize| -> &[Value] {
            match f.get(i) {
                Some(Value::Array(a)) => a.as_slice(),
                _ => &[],
            }
        };
        fn name_at(a: &[Value], i: usize) -> Option<&str> {
            match a.get(i) {
                Some(Value::Str(s)) => Some(s.as_str()),
                _ => None,
            }
        }
        let msg_names = array(l.name);
        let pick = match ix {
            Some(p)
                if name_at(msg_names, p[0]) == Some(names[0].as_str())
                    && name_at(msg_names, p[1]) == Some(names[1].as_str()) =>
            {
                p
            }
            _ => {
                let find = |n: &str| {
                    msg_names
                        .iter()
                        .position(|m| matches!(m, Value::Str(s) if s == n))
                };
                match (find(&names[0]), find(&names[1])) {
                    (Some(a), Some(b)) => [a, b],
                    _ => {
                        let listed: Vec<&str> = (0..msg_names.len())
                            .filter_map(|i| name_at(msg_names, i))
                            .collect();
                        return Err(bad(format!(
                            "joints {:?} and {:?} ([arm] joint_names) not both in the message, which names [{}]",
                            names[0],
                            names[1],
                            listed.join(", ")
                        )));
                    }
                }
            }
        };
        ix = Some(pick);
        let pos = array(l.position);
        if pos.len() != msg_names.len() {
            return Err(bad(format!(
                "{} positions for {} joint names (JointState without positions?)",
                pos.len(),
                msg_names.len()
            )));
        }
        let num = |a: &[Value], i: usize| a[i].as_f64().unwrap_or(f64::NAN);
        let q = [num(pos, pick[0]), num(pos, pick[1])];
        if !(q[0].is_finite() && q[1].is_finite()) {
            return Err(bad(format!("joint position {q:?} is not finite")));
        }
        let qd = l.velocity.map(array).and_then(|v| {
            let qd = [pick[0], pick[1]].map(|i| v.get(i).and_then(Value::as_f64));
            match qd {
                [Some(a), Some(b)]
                    if v.len() == msg_names.len() && a.is_finite() && b.is_finite() =>
                {
                    Some([a, b])
                }
                _ => None,
            }
        });
        let stamp = l
            .stamp
            .and_then(|(h, st)| super::msg::stamp_of(v, h, st))
            .filter(|&s| s != 0)
            .unwrap_or(log_ns as i64);
        skews.push(stamp - log_ns as i64);
        samples.push((stamp, q, qd));
        messages += 1;
        Ok(())
    })?;
    if messages == 0 {
        topics.sort();
        return Err(RecordingError::TopicMissing {
            path: path.to_owned(),
            topic: topic.to_string(),
            available: if topics.is_empty() {
                "(none)".into()
            } else {
                topics.join(", ")
            },
        });
    }
    samples.sort_by_key(|s| s.0);
    samples.dedup_by_key(|s| s.0);
    let all_v = samples.iter().all(|s| s.2.is_some());
    skews.sort_unstable();
    let joints = Joints {
        t_ns: samples.iter().map(|s| s.0).collect(),
        q: samples.iter().map(|s| s.1).collect(),
        qd: all_v.then(|| samples.iter().map(|s| s.2.unwrap_or([0.0; 2])).collect()),
    };
    Ok(RobotTrack {
        joints,
        messages,
        median_skew_ns: skews[skews.len() / 2],
        max_skew_ns: skews.iter().map(|s| s.abs()).max().unwrap_or(0),
        issues,
    })
}

/// The robot's joint origins from TF, and what the reader noticed.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRobot {
    /// The origins over time, in the people's frame.
    pub frames: crate::audit::FrameTrack,
    /// The frame they are expressed in.
    pub root: String,
    /// `/tf` messages read.
    pub messages: usize,
    /// Stamp minus log time, median over the transforms of the chain, ns.
    pub median_skew_ns: i64,
    /// Truncation and reader findings.
    pub issues: Vec<Issue>,
}

/// Reads the origins of `frames` (base to tool) from `/tf` and `/tf_static`,
/// chained to `root` (the people's frame; None: the root of the first
/// frame's tree) at every stamp of a dynamic transform on their chains.
/// A stamp at which a chain cannot be evaluated (a transform that stops)
/// is left out, so the audit reports the gap; frames that are not
/// connected are an error naming both.
pub fn read_frames(
    path: &Path,
    opts: &ReadOptions,
    frames: &[String],
    root: Option<&str>,
) -> Result<FrameRobot, RecordingError> {
    use super::tf::{Buffer, TfDecoder};
    use std::collections::BTreeMap;
    let mut buf = Buffer::new(super::people::TF_TOLERANCE_NS);
    let mut decoders: Vec<(u16, TfDecoder)> = Vec::new();
    // Per child frame: the stamps and log times of its dynamic transforms.
    let mut stamps: BTreeMap<String, Vec<(i64, i64)>> = BTreeMap::new();
    let mut topics: Vec<String> = Vec::new();
    let mut messages = 0usize;
    let issues = recording::scan(path, opts, |ch, log_ns, data| {
        if ch.topic != "/tf" && ch.topic != "/tf_static" {
            if !topics.contains(&ch.topic) {
                topics.push(ch.topic.clone());
            }
            return Ok(());
        }
        let k = match decoders.iter().position(|(id, _)| *id == ch.id) {
            Some(k) => k,
            None => {
                let d = TfDecoder::new(
                    &ch.schema_name,
                    &ch.schema_text,
                    super::people::wire_of(path, ch)?,
                )
                .map_err(|e| RecordingError::Channel {
                    path: path.to_owned(),
                    topic: ch.topic.clone(),
                    type_name: ch.schema_name.clone(),
                    source: Box::new(e.into()),
                })?;
                decoders.push((ch.id, d));
                decoders.len() - 1
            }
        };
        let tfs = decoders[k]
            .1
            .decode(data)
            .map_err(|source| RecordingError::BadDynamic {
                path: path.to_owned(),
                topic: ch.topic.clone(),
                index: messages,
                log_time_ns: log_ns,
                source: Box::new(source),
            })?;
        let is_static = ch.topic == "/tf_static";
        for it in tfs {
            let (parent, child, stamp, tf) = (&it.parent, &it.child, it.stamp_ns, it.tf);
            let finite = tf.t.iter().chain(&tf.q).all(|v| v.is_finite());
            if !finite {
                return Err(RecordingError::Person {
                    path: path.to_owned(),
                    reason: format!(
                        "{}: message {messages} (log time {log_ns} ns): transform {parent:?} -> {child:?} is not finite",
                        ch.topic
                    ),
                });
            }
            let stamp = if stamp == 0 { log_ns as i64 } else { stamp };
            buf.add(parent, child, stamp, tf, is_static);
            if !is_static {
                let c = child.trim_start_matches('/');
                match stamps.get_mut(c) {
                    Some(v) => v.push((stamp, log_ns as i64)),
                    None => {
                        stamps.insert(c.to_string(), vec![(stamp, log_ns as i64)]);
                    }
                }
            }
        }
        messages += 1;
        Ok(())
    })?;
    if messages == 0 {
        topics.sort();
        return Err(RecordingError::TopicMissing {
            path: path.to_owned(),
            topic: "/tf".into(),
            available: if topics.is_empty() {
                "(none)".into()
            } else {
                topics.join(", ")
            },
        });
    }
    let root = match root {
        Some(r) => r.trim_start_matches('/').to_string(),
        None => {
            let mut f = frames[0].trim_start_matches('/').to_string();
            while let Some(p) = buf.parent(&f) {
                f = p;
            }
            f
        }
    };
    // The chains' edges: every frame from each link frame up to the root.
    let mut chain: Vec<String> = Vec::new();
    for f in frames {
        let mut c = f.trim_start_matches('/').to_string();
        while c != root && !chain.contains(&c) {
            chain.push(c.clone());
            match buf.parent(&c) {
                Some(p) => c = p,
                None => break,
            }
        }
    }
    let mut times: Vec<(i64, i64)> = chain
        .iter()
        .filter_map(|c| stamps.get(c))
        .flatten()
        .copied()
        .collect();
    times.sort_unstable();
    times.dedup_by_key(|t| t.0);
    // Connectivity first (a static chain has no stamps): one lookup at the
    // first stamp or 0 names both frames when they are not connected.
    let t_first = times.first().map_or(0, |t| t.0);
    for f in frames {
        if let Err(e @ super::tf::TfError::Unconnected { .. }) = buf.lookup(&root, f, t_first) {
            return Err(RecordingError::Person {
                path: path.to_owned(),
                reason: format!("[robot] link_frames: {e}"),
            });
        }
    }
    let mut track = crate::audit::FrameTrack::default();
    let mut skews = Vec::with_capacity(times.len());
    'time: for &(t, log) in &times {
        let mut pts = Vec::with_capacity(frames.len());
        for f in frames {
            match buf.lookup(&root, f, t) {
                Ok(tf) => pts.push([tf.t[0], tf.t[1]]),
                Err(_) => continue 'time,
            }
        }
        track.t_ns.push(t);
        track.points.push(pts);
        skews.push(t - log);
    }
    skews.sort_unstable();
    Ok(FrameRobot {
        frames: track,
        root,
        messages,
        median_skew_ns: skews.get(skews.len() / 2).copied().unwrap_or(0),
        issues,
    })
}
