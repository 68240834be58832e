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
        let v = l
            .decoder
            .decode(data)
            .map_err(|source| RecordingError::BadDynamic {
                path: path.to_owned(),
                topic: topic.to_string(),
                index: messages,
                log_time_ns: log_ns,
                source: Box::new(source),
            })?;
        let Value::Msg(f) = &v else {
            return Ok(());
        };
        let strings = |i: usize| -> Vec<&str> {
            match f.get(i) {
                Some(Value::Array(a)) => a
                    .iter()
                    .filter_map(|x| match x {
                        Value::Str(s) => Some(s.as_str()),
                        _ => None,
                    })
                    .collect(),
                _ => Vec::new(),
            }
        };
        let floats = |i: usize| -> Vec<f64> {
            match f.get(i) {
                Some(Value::Array(a)) => a.iter().filter_map(Value::as_f64).collect(),
                _ => Vec::new(),
            }
        };
        let msg_names = strings(l.name);
        let pick = match ix {
            Some(p)
                if msg_names.get(p[0]) == Some(&names[0].as_str())
                    && msg_names.get(p[1]) == Some(&names[1].as_str()) =>
            {
                p
            }
            _ => {
                let find = |n: &str| msg_names.iter().position(|m| *m == n);
                match (find(&names[0]), find(&names[1])) {
                    (Some(a), Some(b)) => [a, b],
                    _ => {
                        return Err(bad(format!(
                            "joints {:?} and {:?} ([arm] joint_names) not both in the message, which names [{}]",
                            names[0],
                            names[1],
                            msg_names.join(", ")
                        )))
                    }
                }
            }
        };
        ix = Some(pick);
        let pos = floats(l.position);
        if pos.len() != msg_names.len() {
            return Err(bad(format!(
                "{} positions for {} joint names (JointState without positions?)",
                pos.len(),
                msg_names.len()
            )));
        }
        let q = [pos[pick[0]], pos[pick[1]]];
        if !(q[0].is_finite() && q[1].is_finite()) {
            return Err(bad(format!("joint position {q:?} is not finite")));
        }
        let qd = l.velocity.map(floats).and_then(|v| {
            (v.len() == msg_names.len() && v[pick[0]].is_finite() && v[pick[1]].is_finite())
                .then(|| [v[pick[0]], v[pick[1]]])
        });
        let stamp = l
            .stamp
            .and_then(|(h, st)| super::msg::stamp_of(&v, h, st))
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
