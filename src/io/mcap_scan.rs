//! Streaming MCAP scan on the mcap crate's sans-io linear reader, always with a
//! record length limit (with default options the crate can allocate without
//! bound or abort on a corrupt length field).
//!
//! The scan reads the file front to back through a fixed-size buffer, so memory
//! stays bounded by the largest record or chunk, not the file. A file that
//! ends mid-record (a recorder killed while writing) yields every complete
//! message before the cut and reports [`ScanEnd::Truncated`]; any other
//! malformation is an error naming the byte offset.

use super::RecordingError;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

/// A channel of an MCAP file with its schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// Channel id.
    pub id: u16,
    /// Topic name.
    pub topic: String,
    /// Schema (message type) name, e.g. `geometry_msgs/msg/PointStamped`.
    pub schema_name: String,
    /// Schema encoding, e.g. `ros2msg`.
    pub schema_encoding: String,
    /// Schema text (the `ros2msg` definition; lossy UTF-8, empty without a schema).
    pub schema_text: String,
    /// Message encoding, e.g. `cdr`.
    pub message_encoding: String,
}

/// How a scan ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ScanEnd {
    /// The file ended with its footer and end magic.
    Complete,
    /// The file ended mid-record or without its end; complete messages were kept.
    Truncated {
        /// Bytes read before the cut.
        at_byte: u64,
        /// What the reader reported.
        reason: String,
    },
}

/// What a scan saw besides the messages.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScanSummary {
    /// Header profile (`ros2` for ROS 2 recordings).
    pub profile: String,
    /// Header library (the writer).
    pub library: String,
    /// Bytes read.
    pub bytes: u64,
    /// How the file ended.
    pub end: ScanEnd,
}

fn corrupt(path: &Path, offset: u64, reason: impl Into<String>) -> RecordingError {
    RecordingError::Corrupt {
        path: path.to_owned(),
        offset,
        reason: reason.into(),
    }
}

/// A bounds-checked reader of MCAP record fields (little-endian; strings and
/// byte arrays with a u32 length prefix).
struct Fields<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.at.checked_add(n)?;
        let b = self.data.get(self.at..end)?;
        self.at = end;
        Some(b)
    }
    fn u16(&mut self) -> Option<u16> {
        self.take(2).map(|b| u16::from_le_bytes([b[0], b[1]]))
    }
    fn bytes(&mut self) -> Option<&'a [u8]> {
        let n = self
            .take(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))?;
        self.take(n as usize)
    }
    fn string(&mut self) -> Option<String> {
        std::str::from_utf8(self.bytes()?).ok().map(str::to_owned)
    }
}

/// Reads every message of an MCAP stream in file order and calls
/// `visit(channel, log_time_ns, payload)`. `visit` may stop the scan with an error.
pub fn scan<R: Read>(
    src: R,
    path: &Path,
    record_length_limit: usize,
    mut visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<ScanSummary, RecordingError> {
    let opts = LinearReaderOptions::default().with_record_length_limit(record_length_limit);
    let mut reader = LinearReader::new_with_options(opts);
    let mut schemas: HashMap<u16, (String, String, String)> = HashMap::new();
    // Indexed by channel id: a message lookup is an array access, not a hash.
    let mut channels: Vec<Option<ChannelInfo>> = Vec::new();
    let mut pending_channels: Vec<(u16, u16, String, String)> = Vec::new();
    let mut summary = ScanSummary {
        profile: String::new(),
        library: String::new(),
        bytes: 0,
        end: ScanEnd::Complete,
    };
    let mut at_eof = false;
    let mut first_record = true;
    const READ_CHUNK: usize = 1024 * 1024;
    let mut src = std::io::BufReader::with_capacity(READ_CHUNK, src);
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            Err(e) => {
                if matches!(e, mcap::McapError::BadMagic) && first_record {
                    return Err(RecordingError::NotMcap {
                        path: path.to_owned(),
                    });
                }
                if at_eof {
                    if first_record {
                        return Err(RecordingError::NotMcap {
                            path: path.to_owned(),
                        });
                    }
                    summary.end = ScanEnd::Truncated {
                        at_byte: summary.bytes,
                        reason: e.to_string(),
                    };
                    return Ok(summary);
                }
                return Err(corrupt(path, summary.bytes, e.to_string()));
            }
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                // Exactly what the reader asks for (from a buffered source), so
                // the bytes fed so far end at the record being read: errors
                // name its offset, not the end of a 1 MiB read.
                let buf = reader.insert(need.max(1));
                let n = loop {
                    match src.read(buf) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(e) => {
                            // A truncated compressed stream (rosbag2 file compression)
                            // surfaces as a read error from the decoder.
                            if e.kind() == std::io::ErrorKind::UnexpectedEof && !first_record {
                                break 0;
                            }
                            return Err(RecordingError::Io {
                                path: path.to_owned(),
                                source: e,
                            });
                        }
                    }
                };
                if n == 0 {
                    at_eof = true;
                }
                reader.notify_read(n);
                summary.bytes += n as u64;
            }
            LinearReadEvent::Record { opcode, data } => {
                let was_first = first_record;
                first_record = false;
                match opcode {
                    mcap::records::op::MESSAGE => {
                        if data.len() < 22 {
                            return Err(corrupt(
                                path,
                                summary.bytes,
                                "message record shorter than its header",
                            ));
                        }
                        let channel_id = u16::from_le_bytes([data[0], data[1]]);
                        let mut lt = [0u8; 8];
                        lt.copy_from_slice(&data[6..14]);
                        let log_time = u64::from_le_bytes(lt);
                        let Some(Some(ch)) = channels.get(channel_id as usize) else {
                            return Err(corrupt(
                                path,
                                summary.bytes,
                                format!("message on unknown channel {channel_id}"),
                            ));
                        };
                        visit(ch, log_time, &data[22..])?;
                    }
                    mcap::records::op::HEADER
                    | mcap::records::op::SCHEMA
                    | mcap::records::op::CHANNEL => {
                        // Parsed here with bounds checks: the mcap crate's
                        // record parser reserves whatever a corrupt length
                        // prefix says (gigabytes) before reading.
                        let bad = |what: &str| {
                            corrupt(
                                path,
                                summary.bytes,
                                format!("bad record {opcode:#04x}: {what}"),
                            )
                        };
                        let mut f = Fields { data, at: 0 };
                        match opcode {
                            mcap::records::op::HEADER => {
                                summary.profile = f.string().ok_or_else(|| bad("profile"))?;
                                summary.library = f.string().ok_or_else(|| bad("library"))?;
                            }
                            mcap::records::op::SCHEMA => {
                                let id = f.u16().ok_or_else(|| bad("schema id"))?;
                                let name = f.string().ok_or_else(|| bad("schema name"))?;
                                let encoding = f.string().ok_or_else(|| bad("schema encoding"))?;
                                let text = String::from_utf8_lossy(
                                    f.bytes().ok_or_else(|| bad("schema data"))?,
                                )
                                .into_owned();
                                schemas.insert(id, (name, encoding, text));
                            }
                            _ => {
                                let id = f.u16().ok_or_else(|| bad("channel id"))?;
                                let schema_id = f.u16().ok_or_else(|| bad("channel schema id"))?;
                                let topic = f.string().ok_or_else(|| bad("channel topic"))?;
                                let enc = f.string().ok_or_else(|| bad("message encoding"))?;
                                pending_channels.push((id, schema_id, topic, enc));
                            }
                        }
                        // Resolve channels whose schema is known (schema 0 = none).
                        pending_channels.retain(|(id, sid, topic, enc)| {
                            let schema = if *sid == 0 {
                                Some((String::new(), String::new(), String::new()))
                            } else {
                                schemas.get(sid).cloned()
                            };
                            match schema {
                                Some((name, encoding, text)) => {
                                    let ix = *id as usize;
                                    if channels.len() <= ix {
                                        channels.resize(ix + 1, None);
                                    }
                                    if channels[ix].is_none() {
                                        channels[ix] = Some(ChannelInfo {
                                            id: *id,
                                            topic: topic.clone(),
                                            schema_name: name,
                                            schema_encoding: encoding,
                                            schema_text: text,
                                            message_encoding: enc.clone(),
                                        });
                                    }
                                    false
                                }
                                None => true,
                            }
                        });
                    }
                    _ => {}
                }
                if was_first && opcode != mcap::records::op::HEADER {
                    return Err(corrupt(
                        path,
                        summary.bytes,
                        "first record is not an MCAP header",
                    ));
                }
            }
        }
    }
    Ok(summary)
}
