//! Streaming MCAP scan, coworker's own: the records front to back, each
//! chunk read whole and decompressed at once (the mcap crate's sans-io
//! reader decompressed chunks a few kilobytes at a time, at about twice the
//! instructions of the decompression itself), always with a record length
//! limit, every length and field bounds-checked.
//!
//! Memory stays bounded by the largest record or chunk, not the file. A file
//! that ends mid-record (a recorder killed while writing) yields every
//! complete message before the cut, including a cut chunk's as far as its
//! compressed stream decodes, and reports [`ScanEnd::Truncated`]; any other
//! malformation is an error naming the byte offset.

use super::RecordingError;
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

/// A message visitor: (channel, log time ns, payload).
pub type Visit<'a> = dyn FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError> + 'a;

/// The 8 bytes an MCAP file starts and ends with.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
}

/// Reads up to `buf.len()` bytes (fewer only at the end of the stream). A
/// truncated compressed stream (rosbag2 file compression) surfaces as
/// `UnexpectedEof` from its decoder: the end, once a record was read.
fn fill(src: &mut impl Read, buf: &mut [u8], eof_is_end: bool) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match src.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof && eof_is_end => break,
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// The channels and schemas seen so far, and the scan's bookkeeping.
struct State {
    schemas: HashMap<u16, (String, String, String)>,
    /// Indexed by channel id: a message lookup is an array access.
    channels: Vec<Option<ChannelInfo>>,
    pending: Vec<(u16, u16, String, String)>,
    summary: ScanSummary,
    first_record: bool,
}

impl State {
    /// One record (top level or inside a chunk) at byte `at`.
    fn record(
        &mut self,
        path: &Path,
        at: u64,
        opcode: u8,
        data: &[u8],
        visit: &mut Visit<'_>,
    ) -> Result<(), RecordingError> {
        let was_first = self.first_record;
        self.first_record = false;
        if was_first && opcode != op::HEADER {
            return Err(corrupt(path, at, "first record is not an MCAP header"));
        }
        match opcode {
            op::MESSAGE => {
                if data.len() < 22 {
                    return Err(corrupt(path, at, "message record shorter than its header"));
                }
                let channel_id = u16::from_le_bytes([data[0], data[1]]);
                let mut lt = [0u8; 8];
                lt.copy_from_slice(&data[6..14]);
                let log_time = u64::from_le_bytes(lt);
                let Some(Some(ch)) = self.channels.get(channel_id as usize) else {
                    return Err(corrupt(
                        path,
                        at,
                        format!("message on unknown channel {channel_id}"),
                    ));
                };
                visit(ch, log_time, &data[22..])
            }
            op::HEADER | op::SCHEMA | op::CHANNEL => {
                let bad =
                    |what: &str| corrupt(path, at, format!("bad record {opcode:#04x}: {what}"));
                let mut f = Fields { data, at: 0 };
                match opcode {
                    op::HEADER => {
                        self.summary.profile = f.string().ok_or_else(|| bad("profile"))?;
                        self.summary.library = f.string().ok_or_else(|| bad("library"))?;
                    }
                    op::SCHEMA => {
                        let id = f.u16().ok_or_else(|| bad("schema id"))?;
                        let name = f.string().ok_or_else(|| bad("schema name"))?;
                        let encoding = f.string().ok_or_else(|| bad("schema encoding"))?;
                        let text =
                            String::from_utf8_lossy(f.bytes().ok_or_else(|| bad("schema data"))?)
                                .into_owned();
                        self.schemas.insert(id, (name, encoding, text));
                    }
                    _ => {
                        let id = f.u16().ok_or_else(|| bad("channel id"))?;
                        let schema_id = f.u16().ok_or_else(|| bad("channel schema id"))?;
                        let topic = f.string().ok_or_else(|| bad("channel topic"))?;
                        let enc = f.string().ok_or_else(|| bad("message encoding"))?;
                        self.pending.push((id, schema_id, topic, enc));
                    }
                }
                // Resolve channels whose schema is known (schema 0 = none).
                let (schemas, channels) = (&self.schemas, &mut self.channels);
                self.pending.retain(|(id, sid, topic, enc)| {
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
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// The records of a chunk's uncompressed bytes; `whole` is false for
    /// the salvaged part of a cut chunk, whose last record may be cut.
    fn chunk_records(
        &mut self,
        path: &Path,
        at: u64,
        records: &[u8],
        whole: bool,
        visit: &mut Visit<'_>,
    ) -> Result<(), RecordingError> {
        let mut i = 0usize;
        while i < records.len() {
            let Some(head) = records.get(i..i + 9) else {
                if whole {
                    return Err(corrupt(path, at, "a record cut at the end of its chunk"));
                }
                return Ok(());
            };
            let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
            let end = usize::try_from(len)
                .ok()
                .and_then(|l| (i + 9).checked_add(l))
                .filter(|&e| e <= records.len());
            let Some(end) = end else {
                if whole {
                    return Err(corrupt(
                        path,
                        at,
                        format!("a record of {len} bytes runs past the end of its chunk"),
                    ));
                }
                return Ok(());
            };
            self.record(path, at, head[0], &records[i + 9..end], visit)?;
            i = end;
        }
        Ok(())
    }
}

/// A chunk record's header: (uncompressed size, compression, the offset of
/// its compressed records in `data`, their declared length).
fn chunk_header(data: &[u8]) -> Option<(u64, &str, usize, u64)> {
    let mut f = Fields { data, at: 0 };
    f.take(16)?; // message start and end times
    let size = u64::from_le_bytes(f.take(8)?.try_into().ok()?);
    f.take(4)?; // uncompressed CRC (0: not computed; not checked here)
    let compression = std::str::from_utf8(f.bytes()?).ok()?;
    let len = u64::from_le_bytes(f.take(8)?.try_into().ok()?);
    Some((size, compression, f.at, len))
}

/// Reads every message of an MCAP stream in file order and calls
/// `visit(channel, log_time_ns, payload)`. `visit` may stop the scan with an
/// error.
///
/// Records are read front to back through a 1 MiB buffer; each chunk is read
/// whole and decompressed at once into a reused buffer (both at most the
/// record length limit), so memory stays bounded by the largest chunk. A
/// file cut mid-record keeps every message complete before the cut,
/// including those of a cut chunk as far as its compressed stream decodes,
/// and reports [`ScanEnd::Truncated`]; any other malformation is an error
/// naming the record's byte offset.
pub fn scan<R: Read>(
    src: R,
    path: &Path,
    record_length_limit: usize,
    mut visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<ScanSummary, RecordingError> {
    const READ_CHUNK: usize = 1024 * 1024;
    let mut src = std::io::BufReader::with_capacity(READ_CHUNK, src);
    let io = |source| RecordingError::Io {
        path: path.to_owned(),
        source,
    };
    let mut st = State {
        schemas: HashMap::new(),
        channels: Vec::new(),
        pending: Vec::new(),
        summary: ScanSummary {
            profile: String::new(),
            library: String::new(),
            bytes: 0,
            end: ScanEnd::Complete,
        },
        first_record: true,
    };
    let visit: &mut Visit<'_> = &mut visit;
    let mut magic = [0u8; 8];
    let n = fill(&mut src, &mut magic, false).map_err(io)?;
    if n < 8 || &magic != MAGIC {
        return Err(RecordingError::NotMcap {
            path: path.to_owned(),
        });
    }
    let mut pos = 8u64;
    let (mut data, mut plain) = (Vec::new(), Vec::new());
    let mut zstd = zstd::bulk::Decompressor::new().map_err(io)?;
    let truncated = |st: &mut State, pos: u64, reason: String| {
        if st.first_record {
            return Err(RecordingError::NotMcap {
                path: path.to_owned(),
            });
        }
        st.summary.bytes = pos;
        st.summary.end = ScanEnd::Truncated {
            at_byte: pos,
            reason,
        };
        Ok(std::mem::replace(
            &mut st.summary,
            ScanSummary {
                profile: String::new(),
                library: String::new(),
                bytes: 0,
                end: ScanEnd::Complete,
            },
        ))
    };
    loop {
        let at = pos;
        let mut head = [0u8; 9];
        let n = fill(&mut src, &mut head, !st.first_record).map_err(io)?;
        pos += n as u64;
        if n < 9 {
            return truncated(
                &mut st,
                pos,
                if n == 0 {
                    "the file ends without its footer".into()
                } else {
                    format!("a record header cut after {n} of 9 bytes")
                },
            );
        }
        let opcode = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
        if len > record_length_limit as u64 {
            return Err(corrupt(
                path,
                at,
                format!(
                    "record {opcode:#04x} of {len} bytes is over the record length limit of {record_length_limit} bytes (sensor.record_length_limit_bytes)"
                ),
            ));
        }
        let len = len as usize;
        data.resize(len, 0);
        let got = fill(&mut src, &mut data, !st.first_record).map_err(io)?;
        pos += got as u64;
        if got < len {
            // Cut inside this record: a chunk gives up what decodes.
            if opcode == op::CHUNK && !st.first_record {
                if let Some((size, compression, start, _)) = chunk_header(&data[..got]) {
                    let part = &data[start.min(got)..got];
                    plain.clear();
                    let cap = (size as usize).min(record_length_limit) as u64;
                    let _ = match compression {
                        "" => {
                            plain.extend_from_slice(part);
                            Ok(0)
                        }
                        "zstd" => zstd::stream::read::Decoder::new(part)
                            .and_then(|d| std::io::Read::take(d, cap).read_to_end(&mut plain)),
                        "lz4" => lz4::Decoder::new(part)
                            .and_then(|d| std::io::Read::take(d, cap).read_to_end(&mut plain)),
                        _ => Ok(0),
                    };
                    st.chunk_records(path, at, &plain, false, visit)?;
                }
            }
            return truncated(
                &mut st,
                pos,
                format!("record {opcode:#04x} at byte {at} cut after {got} of {len} bytes"),
            );
        }
        match opcode {
            op::CHUNK => {
                if st.first_record {
                    return Err(corrupt(path, at, "first record is not an MCAP header"));
                }
                let (size, compression, start, rlen) = chunk_header(&data)
                    .ok_or_else(|| corrupt(path, at, "bad chunk record header"))?;
                let records = data
                    .get(start..)
                    .filter(|r| r.len() as u64 == rlen)
                    .ok_or_else(|| {
                        corrupt(path, at, "chunk records length does not match the record")
                    })?;
                if size > record_length_limit as u64 {
                    return Err(corrupt(
                        path,
                        at,
                        format!("chunk of {size} uncompressed bytes is over the record length limit of {record_length_limit} bytes"),
                    ));
                }
                let size = size as usize;
                match compression {
                    "" => {}
                    "zstd" => {
                        plain.clear();
                        plain.reserve(size);
                        let n = zstd
                            .decompress_to_buffer(records, &mut plain)
                            .map_err(|e| corrupt(path, at, format!("zstd chunk: {e}")))?;
                        if n != size {
                            return Err(corrupt(
                                path,
                                at,
                                format!(
                                    "zstd chunk decompressed to {n} bytes, its header says {size}"
                                ),
                            ));
                        }
                    }
                    "lz4" => {
                        plain.clear();
                        let mut d = lz4::Decoder::new(records)
                            .map_err(|e| corrupt(path, at, format!("lz4 chunk: {e}")))?;
                        std::io::Read::take(&mut d, size as u64 + 1)
                            .read_to_end(&mut plain)
                            .map_err(|e| corrupt(path, at, format!("lz4 chunk: {e}")))?;
                        if plain.len() != size {
                            return Err(corrupt(
                                path,
                                at,
                                format!(
                                    "lz4 chunk decompressed to {} bytes, its header says {size}",
                                    plain.len()
                                ),
                            ));
                        }
                    }
                    other => {
                        return Err(corrupt(
                            path,
                            at,
                            format!("unsupported chunk compression {other:?}"),
                        ))
                    }
                }
                let rec: &[u8] = if compression.is_empty() {
                    records
                } else {
                    &plain
                };
                st.chunk_records(path, at, rec, true, visit)?;
            }
            op::FOOTER => {
                st.record(path, at, opcode, &data, visit)?;
                let mut end = [0u8; 8];
                let n = fill(&mut src, &mut end, true).map_err(io)?;
                pos += n as u64;
                if n < 8 {
                    return truncated(&mut st, pos, "the end magic is cut".into());
                }
                if &end != MAGIC {
                    return Err(corrupt(path, pos - 8, "bad end magic after the footer"));
                }
                st.summary.bytes = pos;
                return Ok(st.summary);
            }
            _ => st.record(path, at, opcode, &data, visit)?,
        }
    }
}
