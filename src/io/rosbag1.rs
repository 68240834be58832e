//! ROS 1 bags, format 2.0 (`.bag`): read front to back, in bounded memory.
//!
//! A bag is the magic line `#ROSBAG V2.0\n` and then records, each a
//! length-prefixed header (`name=value` fields, each itself length-prefixed)
//! and a length-prefixed data block, all lengths little-endian `uint32`.
//! The bag header record (op 3) points at the index; chunks (op 5) hold the
//! connection (op 7) and message (op 2) records, uncompressed or compressed
//! with `bz2` or `lz4` (the LZ4 frame format); index records (op 4, after
//! each chunk) and chunk infos (op 6, at the end) only help random access
//! and are skipped: the scan needs no index, so a bag whose recorder was
//! killed (no index, `index_pos` 0) reads the same, with a warning.
//!
//! Messages are the ROS 1 serialisation of the connection's type, whose
//! full definition text the connection header carries
//! (`message_definition`); channels report it with schema encoding
//! `ros1msg` and message encoding `ros1`, and the type name in the ROS 2
//! spelling (`geometry_msgs/PointStamped` becomes
//! `geometry_msgs/msg/PointStamped`), so one set of names and message paths
//! serves both.
//!
//! Every length is checked against the record length limit before anything
//! is allocated, and a chunk's decompressed size against its header. A file
//! that ends mid-record keeps every complete message before the cut (also
//! the complete records of a cut chunk, as far as its compressed stream
//! decodes) and reports [`ScanEnd::Truncated`]; anything else malformed is a
//! [`RecordingError::CorruptBag`] naming the byte offset.

use super::mcap_scan::{ChannelInfo, ScanEnd, ScanSummary};
use super::RecordingError;
use std::io::Read;
use std::path::Path;

/// The first 13 bytes of a format 2.0 bag.
pub const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

const OP_MSG_DATA: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_INDEX_DATA: u8 = 0x04;
const OP_CHUNK: u8 = 0x05;
const OP_CHUNK_INFO: u8 = 0x06;
const OP_CONNECTION: u8 = 0x07;

/// A record header's fields (`name=value`, each length-prefixed), checked
/// once by [`parse_fields`] and then looked up without allocating.
#[derive(Clone, Copy)]
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn iter(self) -> impl Iterator<Item = (&'a [u8], &'a [u8])> {
        let b = self.0;
        let mut i = 0;
        std::iter::from_fn(move || {
            let n = u32_at(b, i)? as usize;
            let f = b.get(i + 4..i + 4 + n)?;
            i += 4 + n;
            let eq = f.iter().position(|&c| c == b'=')?;
            Some((&f[..eq], &f[eq + 1..]))
        })
    }
}

fn u32_at(b: &[u8], i: usize) -> Option<u32> {
    b.get(i..i + 4)
        .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

/// Checks a header block's `name=value` fields.
fn parse_fields(buf: &[u8]) -> Result<Fields<'_>, String> {
    let mut i = 0;
    while i < buf.len() {
        let n = u32_at(buf, i).ok_or("a header field's length is cut short")? as usize;
        i += 4;
        if n > buf.len() - i {
            return Err(format!(
                "a header field of {n} bytes overruns its header ({} bytes left)",
                buf.len() - i
            ));
        }
        if !buf[i..i + n].contains(&b'=') {
            return Err("a header field without '='".into());
        }
        i += n;
    }
    Ok(Fields(buf))
}

fn field<'a>(fields: &Fields<'a>, name: &str) -> Option<&'a [u8]> {
    fields
        .iter()
        .find(|(n, _)| *n == name.as_bytes())
        .map(|(_, v)| v)
}

fn field_u32(fields: &Fields<'_>, name: &str) -> Result<u32, String> {
    match field(fields, name) {
        Some(v) if v.len() == 4 => Ok(u32::from_le_bytes([v[0], v[1], v[2], v[3]])),
        Some(v) => Err(format!("field {name} has {} bytes, expected 4", v.len())),
        None => Err(format!("no {name} field")),
    }
}

fn field_text(fields: &Fields<'_>, name: &str) -> Result<String, String> {
    field(fields, name)
        .map(|v| String::from_utf8_lossy(v).into_owned())
        .ok_or_else(|| format!("no {name} field"))
}

/// `pkg/Type` (ROS 1) as `pkg/msg/Type`; other spellings unchanged.
pub fn ros2_type_name(ros1: &str) -> String {
    match ros1.split('/').collect::<Vec<_>>()[..] {
        [pkg, ty] if !pkg.is_empty() && !ty.is_empty() => format!("{pkg}/msg/{ty}"),
        _ => ros1.to_string(),
    }
}

/// A record's place and parts (header fields and data) in a buffer.
struct Record<'a> {
    op: u8,
    fields: Fields<'a>,
    data: &'a [u8],
}

/// Parses the record at `b[i..]`: Ok(None) when the buffer ends before the
/// record does (a cut), else the record and the index after it.
fn record_at(b: &[u8], i: usize, limit: usize) -> Result<Option<(Record<'_>, usize)>, String> {
    let Some(hlen) = u32_at(b, i) else {
        return Ok(None);
    };
    let hlen = hlen as usize;
    if hlen > limit {
        return Err(format!(
            "a record header of {hlen} bytes exceeds the record length limit ({limit} bytes)"
        ));
    }
    let Some(header) = b.get(i + 4..i + 4 + hlen) else {
        return Ok(None);
    };
    let Some(dlen) = u32_at(b, i + 4 + hlen) else {
        return Ok(None);
    };
    let dlen = dlen as usize;
    if dlen > limit {
        return Err(format!(
            "a record of {dlen} bytes exceeds the record length limit ({limit} bytes)"
        ));
    }
    let start = i + 8 + hlen;
    let Some(data) = b.get(start..start + dlen) else {
        return Ok(None);
    };
    let fields = parse_fields(header)?;
    let op = match field(&fields, "op") {
        Some([op]) => *op,
        Some(v) => return Err(format!("op field of {} bytes", v.len())),
        None => return Err("a record without an op field".into()),
    };
    Ok(Some((Record { op, fields, data }, start + dlen)))
}

/// The connections seen so far, by connection id.
#[derive(Default)]
struct Connections(Vec<Option<ChannelInfo>>);

impl Connections {
    fn add(&mut self, r: &Record<'_>) -> Result<(), String> {
        let conn = field_u32(&r.fields, "conn")?;
        let id = u16::try_from(conn)
            .map_err(|_| format!("connection id {conn} is above 65535 (not supported)"))?;
        let ix = id as usize;
        if self.0.get(ix).is_some_and(Option::is_some) {
            return Ok(()); // repeated in the index section
        }
        let topic = field_text(&r.fields, "topic")?;
        let c = parse_fields(r.data).map_err(|e| format!("connection {conn}: {e}"))?;
        let ty = field_text(&c, "type").map_err(|e| format!("connection {conn}: {e}"))?;
        let text = field(&c, "message_definition")
            .map(|v| String::from_utf8_lossy(v).into_owned())
            .unwrap_or_default();
        if self.0.len() <= ix {
            self.0.resize(ix + 1, None);
        }
        self.0[ix] = Some(ChannelInfo {
            id,
            topic,
            schema_name: ros2_type_name(&ty),
            schema_encoding: "ros1msg".into(),
            schema_text: text,
            message_encoding: "ros1".into(),
        });
        Ok(())
    }

    fn get(&self, r: &Record<'_>) -> Result<&ChannelInfo, String> {
        let conn = field_u32(&r.fields, "conn")?;
        self.0
            .get(conn as usize)
            .and_then(Option::as_ref)
            .ok_or_else(|| {
                format!("a message on connection {conn}, which no connection record declared")
            })
    }
}

/// A message record's log time, ns.
fn log_time(r: &Record<'_>) -> Result<u64, String> {
    match field(&r.fields, "time") {
        Some(v) if v.len() == 8 => {
            let sec = u32::from_le_bytes([v[0], v[1], v[2], v[3]]) as u64;
            let nsec = u32::from_le_bytes([v[4], v[5], v[6], v[7]]) as u64;
            Ok(sec * 1_000_000_000 + nsec)
        }
        Some(v) => Err(format!("time field of {} bytes, expected 8", v.len())),
        None => Err("a message record without a time field".into()),
    }
}

/// Reads up to `n` bytes into `buf` (cleared first); returns whether all came.
fn read_exact_or_cut(src: &mut impl Read, n: usize, buf: &mut Vec<u8>) -> std::io::Result<bool> {
    buf.clear();
    let got = src.take(n as u64).read_to_end(buf)?;
    Ok(got == n)
}

/// Scans a ROS 1 bag and calls `visit(channel, log_time_ns, payload)` for
/// every message in file order. Returns the scan summary and warnings (a
/// bag without index).
pub fn scan_file(
    path: &Path,
    limit: usize,
    visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<(ScanSummary, Vec<String>), RecordingError> {
    let f = std::fs::File::open(path).map_err(|source| RecordingError::Io {
        path: path.to_owned(),
        source,
    })?;
    scan(
        std::io::BufReader::with_capacity(1 << 20, f),
        path,
        limit,
        visit,
    )
}

/// [`scan_file`] over any byte stream (`path` names it in errors).
pub fn scan<R: Read>(
    mut src: R,
    path: &Path,
    limit: usize,
    mut visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<(ScanSummary, Vec<String>), RecordingError> {
    let corrupt = |offset: u64, reason: String| RecordingError::CorruptBag {
        path: path.to_owned(),
        offset,
        reason,
    };
    let io = |source| RecordingError::Io {
        path: path.to_owned(),
        source,
    };
    let mut summary = ScanSummary {
        profile: "ros1".into(),
        library: "rosbag 2.0".into(),
        bytes: 0,
        end: ScanEnd::Complete,
    };
    let mut warnings = Vec::new();
    let mut magic = Vec::new();
    if !read_exact_or_cut(&mut src, MAGIC.len(), &mut magic).map_err(io)? || magic != MAGIC {
        let what = if magic.starts_with(b"#ROSBAG V") {
            format!(
                "bag format {:?} is not supported (coworker reads format 2.0)",
                String::from_utf8_lossy(&magic[9..]).trim()
            )
        } else {
            "not a ROS 1 bag (missing the `#ROSBAG V2.0` line)".to_string()
        };
        return Err(corrupt(0, what));
    }
    let mut pos = MAGIC.len() as u64;
    let mut conns = Connections::default();
    let mut head = Vec::new();
    let mut data = Vec::new();
    let mut plain = Vec::new();
    let mut saw_header = false;
    let mut index_at = 0u64;
    let cut = |summary: &mut ScanSummary, at: u64, what: &str| {
        summary.bytes = at;
        summary.end = ScanEnd::Truncated {
            at_byte: at,
            reason: format!("the file ends inside {what}"),
        };
    };
    loop {
        // Header length, header, data length, data: a short read of any is a cut.
        let record_at = pos;
        if !read_exact_or_cut(&mut src, 4, &mut head).map_err(io)? {
            if head.is_empty() {
                break;
            }
            cut(
                &mut summary,
                pos + head.len() as u64,
                "a record's header length",
            );
            break;
        }
        let hlen = u32::from_le_bytes([head[0], head[1], head[2], head[3]]) as usize;
        if hlen > limit {
            return Err(corrupt(
                record_at,
                format!("a record header of {hlen} bytes exceeds the record length limit ({limit} bytes)"),
            ));
        }
        if !read_exact_or_cut(&mut src, hlen + 4, &mut head).map_err(io)? {
            cut(&mut summary, pos + 4 + head.len() as u64, "a record header");
            break;
        }
        let dlen = u32_at(&head, hlen).unwrap_or(0) as usize;
        head.truncate(hlen);
        if dlen > limit {
            return Err(corrupt(
                record_at,
                format!("a record of {dlen} bytes exceeds the record length limit ({limit} bytes)"),
            ));
        }
        let whole = read_exact_or_cut(&mut src, dlen, &mut data).map_err(io)?;
        pos += 8 + hlen as u64 + data.len() as u64;
        let fields = parse_fields(&head).map_err(|e| corrupt(record_at, e))?;
        let op = match field(&fields, "op") {
            Some([op]) => *op,
            _ => {
                return Err(corrupt(
                    record_at,
                    "a record without a one-byte op field".into(),
                ))
            }
        };
        if !whole && op != OP_CHUNK {
            cut(&mut summary, pos, "a record's data");
            break;
        }
        let r = Record {
            op,
            fields,
            data: &data,
        };
        if !saw_header && op != OP_BAG_HEADER {
            return Err(corrupt(
                record_at,
                "the first record is not the bag header".into(),
            ));
        }
        match op {
            OP_BAG_HEADER => {
                saw_header = true;
                let index_pos = match field(&r.fields, "index_pos") {
                    Some(v) if v.len() == 8 => u64::from_le_bytes(v.try_into().unwrap_or([0; 8])),
                    _ => {
                        return Err(corrupt(
                            record_at,
                            "bag header without an 8-byte index_pos".into(),
                        ))
                    }
                };
                index_at = index_pos;
                if index_pos == 0 {
                    warnings.push(format!(
                        "{}: the bag has no index (its recorder was stopped before closing it); read by scanning every chunk",
                        path.display()
                    ));
                }
            }
            OP_CHUNK => {
                let ok = chunk(&r, whole, limit, &mut plain, &mut conns, &mut visit).map_err(
                    |e| match e {
                        Fail::Bad(reason) => corrupt(record_at, reason),
                        Fail::Visit(e) => e,
                    },
                )?;
                if !whole || !ok {
                    cut(&mut summary, pos, "a chunk");
                    break;
                }
            }
            OP_CONNECTION => conns.add(&r).map_err(|e| corrupt(record_at, e))?,
            OP_MSG_DATA => {
                let ch = conns.get(&r).map_err(|e| corrupt(record_at, e))?;
                let t = log_time(&r).map_err(|e| corrupt(record_at, e))?;
                visit(ch, t, r.data)?;
            }
            OP_INDEX_DATA | OP_CHUNK_INFO => {}
            other => {
                return Err(corrupt(
                    record_at,
                    format!("unknown record op {other:#04x}"),
                ))
            }
        }
    }
    if summary.end == ScanEnd::Complete {
        summary.bytes = pos;
        if index_at > pos {
            summary.end = ScanEnd::Truncated {
                at_byte: pos,
                reason: format!("the file ends at byte {pos}, before its index at byte {index_at}"),
            };
        }
    }
    Ok((summary, warnings))
}

/// Why a chunk failed: bad bytes (an offset is added by the caller) or the visitor's error.
enum Fail {
    Bad(String),
    Visit(RecordingError),
}

/// Decodes one chunk's records. `whole`: the chunk record was read to its
/// end; otherwise (a cut file) every complete record the readable part
/// holds is visited. Returns false when the records stop short (cut).
fn chunk(
    r: &Record<'_>,
    whole: bool,
    limit: usize,
    plain: &mut Vec<u8>,
    conns: &mut Connections,
    visit: &mut impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<bool, Fail> {
    let compression = field_text(&r.fields, "compression").map_err(Fail::Bad)?;
    let size = field_u32(&r.fields, "size").map_err(Fail::Bad)? as usize;
    if size > limit {
        return Err(Fail::Bad(format!(
            "a chunk of {size} bytes (uncompressed) exceeds the record length limit ({limit} bytes)"
        )));
    }
    plain.clear();
    let body: &[u8] = match compression.as_str() {
        "none" => r.data,
        "bz2" | "lz4" => {
            let res = if compression == "bz2" {
                bzip2::read::BzDecoder::new(r.data)
                    .take(size as u64 + 1)
                    .read_to_end(plain)
            } else {
                match lz4::Decoder::new(r.data) {
                    Ok(d) => d.take(size as u64 + 1).read_to_end(plain),
                    Err(e) => Err(e),
                }
            };
            if let Err(e) = res {
                if whole {
                    return Err(Fail::Bad(format!("{compression} chunk: {e}")));
                }
            }
            plain
        }
        other => {
            return Err(Fail::Bad(format!(
                "chunk compression {other:?} is not supported (none, bz2 and lz4 are)"
            )))
        }
    };
    if whole && body.len() != size {
        return Err(Fail::Bad(format!(
            "the chunk holds {} bytes, its header says {size}",
            body.len()
        )));
    }
    let mut i = 0;
    while i < body.len() {
        let Some((rec, next)) = record_at(body, i, limit)
            .map_err(|e| Fail::Bad(format!("in the chunk at byte {i}: {e}")))?
        else {
            if whole {
                return Err(Fail::Bad(format!(
                    "a record at byte {i} of the chunk overruns it"
                )));
            }
            return Ok(false);
        };
        match rec.op {
            OP_CONNECTION => conns.add(&rec).map_err(Fail::Bad)?,
            OP_MSG_DATA => {
                let ch = conns.get(&rec).map_err(Fail::Bad)?;
                let t = log_time(&rec).map_err(Fail::Bad)?;
                visit(ch, t, rec.data).map_err(Fail::Visit)?;
            }
            other => {
                return Err(Fail::Bad(format!(
                    "record op {other:#04x} inside a chunk (only connections and messages belong there)"
                )))
            }
        }
        i = next;
    }
    Ok(whole)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(fields: &[(&str, &[u8])], data: &[u8]) -> Vec<u8> {
        let mut h = Vec::new();
        for (n, v) in fields {
            h.extend_from_slice(&((n.len() + 1 + v.len()) as u32).to_le_bytes());
            h.extend_from_slice(n.as_bytes());
            h.push(b'=');
            h.extend_from_slice(v);
        }
        let mut out = (h.len() as u32).to_le_bytes().to_vec();
        out.extend_from_slice(&h);
        out.extend_from_slice(&(data.len() as u32).to_le_bytes());
        out.extend_from_slice(data);
        out
    }

    /// A bag worked by hand: header, one uncompressed chunk with a
    /// connection and two `std_msgs/Int32` messages.
    /// `index_pos` 1: the real end of the chunk; 0: no index.
    fn bag(index_pos: u64) -> Vec<u8> {
        let conn_hdr = rec(
            &[
                ("topic", b"/n"),
                ("type", b"std_msgs/Int32"),
                ("md5sum", b"da5909fbe378aeaf85e547e830cc1bb7"),
                ("message_definition", b"int32 data\n"),
            ],
            &[],
        );
        // The connection record's data is a header block without the lengths around it.
        let conn_data = &conn_hdr[4..conn_hdr.len() - 4];
        let mut inner = rec(
            &[
                ("op", &[7]),
                ("conn", &0u32.to_le_bytes()),
                ("topic", b"/n"),
            ],
            conn_data,
        );
        for (k, v) in [(1u32, 5i32), (2, -7)] {
            let mut t = k.to_le_bytes().to_vec();
            t.extend_from_slice(&250u32.to_le_bytes());
            inner.extend(rec(
                &[("op", &[2]), ("conn", &0u32.to_le_bytes()), ("time", &t)],
                &v.to_le_bytes(),
            ));
        }
        let mut b = MAGIC.to_vec();
        b.extend(rec(
            &[
                ("op", &[3]),
                ("index_pos", &index_pos.to_le_bytes()),
                ("conn_count", &1u32.to_le_bytes()),
                ("chunk_count", &1u32.to_le_bytes()),
            ],
            &[b' '; 16],
        ));
        b.extend(rec(
            &[
                ("op", &[5]),
                ("compression", b"none"),
                ("size", &(inner.len() as u32).to_le_bytes()),
            ],
            &inner,
        ));
        // The index would start where the chunk ends (none follows here).
        if index_pos == 1 {
            let end = b.len() as u64;
            b[39..47].copy_from_slice(&end.to_le_bytes());
        }
        b
    }

    type Got = (Vec<(String, u64, Vec<u8>)>, ScanSummary, Vec<String>);

    fn read(b: &[u8]) -> Result<Got, RecordingError> {
        let mut got = Vec::new();
        let (s, w) = scan(b, Path::new("t.bag"), 1 << 20, |ch, t, d| {
            got.push((
                format!("{} {} {}", ch.topic, ch.schema_name, ch.message_encoding),
                t,
                d.to_vec(),
            ));
            Ok(())
        })?;
        Ok((got, s, w))
    }

    #[test]
    fn a_bag_worked_by_hand_reads_back() {
        let (got, s, w) = read(&bag(1)).expect("reads");
        assert_eq!(s.end, ScanEnd::Complete);
        assert!(w.is_empty());
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].0, "/n std_msgs/msg/Int32 ros1");
        assert_eq!(got[0].1, 1_000_000_250);
        assert_eq!(got[1].2, (-7i32).to_le_bytes());
        let (_, _, w) = read(&bag(0)).expect("reads");
        assert!(w[0].contains("no index"), "{w:?}");
    }

    #[test]
    fn every_cut_keeps_exactly_the_complete_messages() {
        let b = bag(1);
        let full = read(&b).expect("full").0;
        // The end of each message record in the file.
        let ends: Vec<usize> = {
            let mut v = Vec::new();
            let n = b.len();
            let mut i = MAGIC.len();
            while let Some((r, next)) = record_at(&b, i, 1 << 20).expect("records") {
                if r.op == OP_CHUNK {
                    let body_start = next - r.data.len();
                    let mut j = 0;
                    while let Some((m, nj)) = record_at(r.data, j, 1 << 20).expect("inner") {
                        if m.op == OP_MSG_DATA {
                            v.push(body_start + nj);
                        }
                        j = nj;
                    }
                }
                i = next;
                if i >= n {
                    break;
                }
            }
            v
        };
        assert_eq!(ends.len(), 2);
        for cut in MAGIC.len() + 1..b.len() {
            match read(&b[..cut]) {
                Ok((got, s, _)) => {
                    let want = ends.iter().filter(|&&e| e <= cut).count();
                    assert_eq!(got, full[..want], "cut at {cut}");
                    assert!(matches!(s.end, ScanEnd::Truncated { .. }), "cut at {cut}");
                }
                Err(e) => panic!("cut at {cut}: {e}"),
            }
        }
    }

    #[test]
    fn bad_bytes_name_the_offset_and_never_panic() {
        let e = read(b"#ROSBAG V1.2\nxx").expect_err("old format");
        assert!(e.to_string().contains("1.2"), "{e}");
        let e = read(b"PK\x03\x04 not a bag at all").expect_err("not a bag");
        assert!(e.to_string().contains("not a ROS 1 bag"), "{e}");
        let b = bag(1);
        for i in MAGIC.len()..b.len() {
            for bit in [0x01u8, 0x80] {
                let mut c = b.clone();
                c[i] ^= bit;
                let _ = read(&c);
            }
        }
        let mut c = b.clone();
        let at = MAGIC.len();
        c[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = read(&c).expect_err("huge header");
        assert!(e.to_string().contains(&format!("at byte {at}")), "{e}");
    }

    #[test]
    fn type_names_take_the_ros2_spelling() {
        assert_eq!(ros2_type_name("tf/tfMessage"), "tf/msg/tfMessage");
        assert_eq!(
            ros2_type_name("geometry_msgs/msg/Point"),
            "geometry_msgs/msg/Point"
        );
        assert_eq!(ros2_type_name("Header"), "Header");
    }
}
