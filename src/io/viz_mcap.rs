//! The `viz.mcap` replay of a closed-loop run for Foxglove: one
//! `foxglove.SceneUpdate` per sensor step on `/coworker/scene` and the
//! run's events as `foxglove.Log` on `/coworker/events`, JSON encoding with
//! JSON schemas, zstd chunks. Log times are seconds since the recording's
//! first sample (as in the report's findings). Written atomically.

use super::atomic;
use crate::sim::viz::{
    json_schema, log, nanos, scene_update, SceneUpdate, VizEvent, VizFrame, LOG, SCENE_UPDATE,
};
use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

/// Scene topic.
pub const SCENE_TOPIC: &str = "/coworker/scene";
/// Event topic.
pub const EVENT_TOPIC: &str = "/coworker/events";

/// Why the replay could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", path.display())]
pub struct VizError {
    /// The file.
    pub path: PathBuf,
    /// What went wrong.
    pub message: String,
}

/// Writes the frames and events to `path`.
pub fn write_viz(
    path: &Path,
    frames: &[VizFrame],
    events: &[VizEvent],
    body_radius_m: f64,
) -> Result<(), VizError> {
    write_scenes(
        path,
        frames
            .iter()
            .map(|f| (f.t_s, scene_update(f, body_radius_m))),
        events,
    )
}

/// Writes `foxglove.SceneUpdate` messages ((time s, message), in time
/// order) and the events to `path`.
pub fn write_scenes(
    path: &Path,
    scenes: impl IntoIterator<Item = (f64, SceneUpdate)>,
    events: &[VizEvent],
) -> Result<(), VizError> {
    let e = |m: String| VizError {
        path: path.to_owned(),
        message: m,
    };
    let mut buf = Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .profile("")
            .library(crate::WRITTEN_BY)
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(1024 * 1024))
            .create(&mut buf)
            .map_err(|x| e(x.to_string()))?;
        let meta = BTreeMap::new();
        let s1 = w
            .add_schema(
                SCENE_UPDATE,
                "jsonschema",
                json_schema(SCENE_UPDATE).as_bytes(),
            )
            .map_err(|x| e(x.to_string()))?;
        let c1 = w
            .add_channel(s1, SCENE_TOPIC, "json", &meta)
            .map_err(|x| e(x.to_string()))?;
        let s2 = w
            .add_schema(LOG, "jsonschema", json_schema(LOG).as_bytes())
            .map_err(|x| e(x.to_string()))?;
        let c2 = w
            .add_channel(s2, EVENT_TOPIC, "json", &meta)
            .map_err(|x| e(x.to_string()))?;
        // Messages in log-time order: frames and events merged.
        let mut seq = 0u32;
        // One buffer for the JSON text of every message.
        let mut text = Vec::new();
        let mut put = |channel_id: u16, t_s: f64, msg: &dyn erased::Json| {
            let t = nanos(t_s);
            let h = mcap::records::MessageHeader {
                channel_id,
                sequence: seq,
                log_time: t,
                publish_time: t,
            };
            seq += 1;
            text.clear();
            msg.write(&mut text).map_err(|x| e(x.to_string()))?;
            w.write_to_known_channel(&h, &text)
                .map_err(|x| e(x.to_string()))
        };
        let mut ev = events.iter().peekable();
        for (t_s, scene) in scenes {
            while let Some(x) = ev.next_if(|x| x.t_s <= t_s) {
                put(c2, x.t_s, &log(x))?;
            }
            put(c1, t_s, &scene)?;
        }
        for x in ev {
            put(c2, x.t_s, &log(x))?;
        }
        w.finish().map_err(|x| e(x.to_string()))?;
    }
    atomic::write_file(path, &buf.into_inner()).map_err(|x| e(x.to_string()))
}

mod erased {
    /// A message written as JSON text into a buffer.
    pub trait Json {
        fn write(&self, out: &mut Vec<u8>) -> serde_json::Result<()>;
    }

    impl<T: serde::Serialize> Json for T {
        fn write(&self, out: &mut Vec<u8>) -> serde_json::Result<()> {
            serde_json::to_writer(out, self)
        }
    }
}
