//! rosbag2 sqlite3 storage (`*.db3`), the default of `ros2 bag record` up to
//! ROS 2 Humble: a `topics` table (id, name, type, serialization_format),
//! a `messages` table (id, topic_id, timestamp, data) and, from Iron on, a
//! `message_definitions` table (topic_type, encoding,
//! encoded_message_definition) and a `schema` table (schema_version,
//! ros_distro).
//!
//! The file is untrusted: it is opened read-only with `trusted_schema` off,
//! SQLite's defensive mode on and the longest string or blob capped at the
//! record length limit; a database with views or triggers is refused, and
//! the tables' columns are checked before anything is read.
//!
//! Messages stream in timestamp order (rowid breaks ties): through the
//! `timestamp` index where the recorder made one, else SQLite's sorter,
//! which spills to temporary files, so memory stays bounded either way. A
//! type without a `ros2msg` definition in the file (every Humble file)
//! takes its definition from the message [`Library`]. A file shorter than
//! its header says (a recorder killed mid-write) is read in rowid (write)
//! order up to the first unreadable page: every message before it is kept
//! and the scan reports [`ScanEnd::Truncated`]; any other failure is a
//! [`RecordingError::CorruptDb`] naming the table and row.

use super::mcap_scan::{ChannelInfo, ScanEnd, ScanSummary};
use super::msg::library::Library;
use super::RecordingError;
use rusqlite::config::DbConfig;
use rusqlite::limits::Limit;
use rusqlite::{Connection, OpenFlags};
use std::collections::HashMap;
use std::path::Path;

/// The 16 bytes every SQLite 3 database starts with.
pub const MAGIC: &[u8] = b"SQLite format 3\0";

/// What the database header says about the file's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Geometry {
    page_size: u64,
    /// Pages the header declares (None where the field is stale).
    pages: Option<u64>,
}

fn geometry(head: &[u8]) -> Option<Geometry> {
    if head.len() < 100 || &head[..16] != MAGIC {
        return None;
    }
    let ps = u16::from_be_bytes([head[16], head[17]]) as u64;
    let page_size = if ps == 1 { 65536 } else { ps };
    // A power of two from 512 to 65536, or it is not a database.
    if !(page_size.is_power_of_two() && (512..=65536).contains(&page_size)) {
        return None;
    }
    let be = |i: usize| u32::from_be_bytes([head[i], head[i + 1], head[i + 2], head[i + 3]]);
    // The in-header size is valid when "version-valid-for" equals the change counter.
    let pages = (be(92) == be(24) && be(28) > 0).then(|| be(28) as u64);
    Some(Geometry { page_size, pages })
}

/// How message payloads are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Payloads {
    /// As serialised.
    Plain,
    /// Each one a zstd frame (`compression_mode: message`).
    Zstd,
}

/// Scans a `.db3` file: `visit(channel, log_time_ns, payload)` for every
/// message in timestamp order. `name` is the path errors report (the
/// compressed file when `file` is its decompressed copy). Returns the scan
/// summary and warnings.
pub fn scan_file(
    file: &Path,
    name: &Path,
    payloads: Payloads,
    limit: usize,
    lib: &Library,
    visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<(ScanSummary, Vec<String>), RecordingError> {
    scan_file_with(file, name, payloads, limit, lib, true, visit)
}

/// [`scan_file`], with coworker's own page reader (`pages`) or SQLite's
/// query alone.
fn scan_file_with(
    file: &Path,
    name: &Path,
    payloads: Payloads,
    limit: usize,
    lib: &Library,
    pages: bool,
    mut visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<(ScanSummary, Vec<String>), RecordingError> {
    let bad = |place: &str, reason: String| RecordingError::CorruptDb {
        path: name.to_owned(),
        place: place.to_string(),
        reason,
    };
    let io = |source| RecordingError::Io {
        path: name.to_owned(),
        source,
    };
    let len = std::fs::metadata(file).map_err(io)?.len();
    if len == 0 {
        return Err(RecordingError::Empty {
            path: name.to_owned(),
        });
    }
    let mut head = [0u8; 100];
    {
        use std::io::Read;
        let mut f = std::fs::File::open(file).map_err(io)?;
        let n = f.read(&mut head).map_err(io)?;
        if n < 100 {
            return Err(bad(
                "header",
                format!("{n} bytes, shorter than an SQLite header"),
            ));
        }
    }
    let g = geometry(&head).ok_or_else(|| {
        bad(
            "header",
            "not an SQLite 3 database (missing the `SQLite format 3` header)".into(),
        )
    })?;
    let truncated = len % g.page_size != 0 || g.pages.is_some_and(|p| len < p * g.page_size);
    // SQLite refuses a file shorter than its header's page count: a copy of
    // its whole pages, padded with zero pages up to that count, opens and
    // reads up to the first missing page (a zero page is malformed).
    let _copy;
    let file = if truncated {
        // Padding is sparse, but a header may claim anything: at most 16
        // times the file (and 64 MiB); a root page beyond that is an error.
        let cap = (len.saturating_mul(16).max(64 << 20)) / g.page_size;
        let pages = g
            .pages
            .unwrap_or(0)
            .max(len.div_ceil(g.page_size))
            .min(cap.max(len.div_ceil(g.page_size)));
        let tmp = super::rosbag2::TempFile::new("db3");
        let copy = (|| -> std::io::Result<()> {
            use std::io::{Seek, SeekFrom, Write};
            // Only whole pages: a page's cells sit at its end, so a cut
            // page's pointers would lead into the missing part.
            let whole = len / g.page_size * g.page_size;
            let mut dst = std::fs::File::create(&tmp.0)?;
            std::io::copy(
                &mut std::io::Read::take(std::fs::File::open(file)?, whole),
                &mut dst,
            )?;
            dst.set_len(pages * g.page_size)?;
            dst.seek(SeekFrom::Start(28))?;
            dst.write_all(&u32::try_from(pages).unwrap_or(u32::MAX).to_be_bytes())?;
            Ok(())
        })();
        copy.map_err(|source| RecordingError::Io {
            path: tmp.0.clone(),
            source,
        })?;
        _copy = tmp;
        _copy.0.as_path()
    } else {
        file
    };
    let conn = open(file).map_err(|e| bad("open", e.to_string()))?;
    check_shape(&conn).map_err(|(place, why)| bad(&place, why))?;
    conn.set_limit(
        Limit::SQLITE_LIMIT_LENGTH,
        limit.min(i32::MAX as usize) as i32,
    )
    .map_err(|e| bad("open", e.to_string()))?;
    let (channels, by_id, warnings) =
        topics(&conn, name, lib).map_err(|(place, why)| bad(&place, why))?;
    let distro = conn
        .query_row("SELECT ros_distro FROM schema LIMIT 1", [], |r| {
            r.get::<_, String>(0)
        })
        .ok();
    let mut summary = ScanSummary {
        profile: "ros2".into(),
        library: match distro {
            Some(d) => format!("rosbag2 sqlite3 ({d})"),
            None => "rosbag2 sqlite3".into(),
        },
        bytes: len,
        end: ScanEnd::Complete,
    };
    if pages
        && !truncated
        && scan_pages(
            &conn, file, name, payloads, limit, &channels, &by_id, &mut visit,
        )?
    {
        return Ok((summary, warnings));
    }
    let sql = if truncated {
        "SELECT id, topic_id, timestamp, data FROM messages ORDER BY id"
    } else {
        "SELECT id, topic_id, timestamp, data FROM messages ORDER BY timestamp, id"
    };
    let mut stmt = match conn.prepare(sql) {
        Ok(s) => s,
        Err(e) => {
            return match cut_or(truncated, &mut summary, "messages", e) {
                Ok(()) => Ok((summary, warnings)),
                Err(e) => Err(bad("messages", e)),
            }
        }
    };
    let mut rows = match stmt.query([]) {
        Ok(r) => r,
        Err(e) => {
            return match cut_or(truncated, &mut summary, "messages", e) {
                Ok(()) => Ok((summary, warnings)),
                Err(e) => Err(bad("messages", e)),
            }
        }
    };
    let mut dec = zstd::bulk::Decompressor::new().map_err(io)?;
    let mut buf = Vec::new();
    let mut last: Option<i64> = None;
    let mut last_topic: Option<(i64, usize)> = None;
    loop {
        let row = match rows.next() {
            Ok(Some(r)) => r,
            Ok(None) => break,
            Err(e) => {
                let place = match last {
                    Some(id) => format!("messages, after row id {id}"),
                    None => "messages, first row".into(),
                };
                return match cut_or(truncated, &mut summary, &place, e) {
                    Ok(()) => Ok((summary, warnings)),
                    Err(e) => Err(bad(&place, e)),
                };
            }
        };
        let cell = |i: usize| row.get_ref(i);
        if truncated {
            // A row on a missing page reads as NULLs: the cut.
            if let Err(e) = cell(1).and_then(|v| Ok(v.as_i64()?)) {
                let place = format!("messages, after row id {}", last.unwrap_or(0));
                let e = rusqlite::Error::InvalidColumnType(
                    1,
                    e.to_string(),
                    rusqlite::types::Type::Null,
                );
                cut_or(true, &mut summary, &place, e).ok();
                return Ok((summary, warnings));
            }
        }
        let id: i64 = cell(0)
            .and_then(|v| Ok(v.as_i64()?))
            .map_err(|e| bad("messages", format!("a row's id: {e}")))?;
        let place = || format!("messages row id {id}");
        let topic: i64 = cell(1)
            .and_then(|v| Ok(v.as_i64()?))
            .map_err(|e| bad(&place(), format!("topic_id: {e}")))?;
        let ts: i64 = cell(2)
            .and_then(|v| Ok(v.as_i64()?))
            .map_err(|e| bad(&place(), format!("timestamp: {e}")))?;
        let data = cell(3)
            .and_then(|v| Ok(v.as_blob()?))
            .map_err(|e| bad(&place(), format!("data: {e}")))?;
        // The previous message's topic first: no hash per message on a run.
        if last_topic.is_none_or(|(t, _)| t != topic) {
            last_topic = usize::try_from(topic)
                .ok()
                .and_then(|t| by_id.get(&t))
                .map(|&i| (topic, i));
        }
        let ch = last_topic.map(|(_, i)| &channels[i]).ok_or_else(|| {
            bad(
                &place(),
                format!("topic_id {topic} is not in the topics table"),
            )
        })?;
        let t = u64::try_from(ts).map_err(|_| bad(&place(), format!("negative timestamp {ts}")))?;
        last = Some(id);
        match payloads {
            Payloads::Plain => visit(ch, t, data)?,
            Payloads::Zstd => {
                super::rosbag2::unzstd(&mut dec, &mut buf, data, limit)
                    .map_err(|e| bad(&place(), format!("zstd payload on {:?}: {e}", ch.topic)))?;
                visit(ch, t, &buf)?;
            }
        }
    }
    Ok((summary, warnings))
}

/// A message visitor: (channel, log time ns, payload).
type Visit<'a> = dyn FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError> + 'a;

/// The fast path: the `messages` table's own b-tree leaves, in rowid order,
/// read by [`sqlite_pages`](super::sqlite_pages) instead of SQLite's
/// virtual machine (about 5x fewer instructions a message). It applies when
/// the table has rosbag2's exact columns (`id INTEGER PRIMARY KEY`, so the
/// rowid, then `topic_id`, `timestamp`, `data`), the file holds every page
/// (no write-ahead log beside it, not truncated), and a first pass finds
/// every row well formed, on a known topic, with its timestamp no earlier
/// than the previous row's: rowid order is then exactly `ORDER BY
/// timestamp, id`. Anything else returns Ok(false) before a message is
/// visited, and SQLite reads the file as before (its errors, its sorter).
#[allow(clippy::too_many_arguments)]
fn scan_pages(
    conn: &Connection,
    file: &Path,
    name: &Path,
    payloads: Payloads,
    limit: usize,
    channels: &[ChannelInfo],
    by_id: &HashMap<usize, usize>,
    visit: &mut Visit<'_>,
) -> Result<bool, RecordingError> {
    use super::sqlite_pages::{int_int, int_int_int_blob, Db, Stop};
    let wal = {
        let mut w = file.as_os_str().to_owned();
        w.push("-wal");
        std::fs::metadata(&w).is_ok_and(|m| m.len() > 0)
    };
    if wal && Db::wal_mode(file) {
        return Ok(false);
    }
    // rosbag2's columns, in its order, the id the rowid.
    let cols: rusqlite::Result<Vec<(i64, String, String, i64)>> = conn
        .prepare("SELECT cid, name, type, pk FROM pragma_table_info('messages')")
        .and_then(|mut st| {
            st.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))?
                .collect()
        });
    let want = [
        ("id", "INTEGER", 1),
        ("topic_id", "INTEGER", 0),
        ("timestamp", "INTEGER", 0),
        ("data", "BLOB", 0),
    ];
    let shape_ok = cols.is_ok_and(|c| {
        c.len() == 4
            && c.iter().zip(want).enumerate().all(|(i, (c, w))| {
                c.0 == i as i64 && c.1 == w.0 && c.2.eq_ignore_ascii_case(w.1) && c.3 == w.2
            })
    });
    let root: Option<u32> = conn
        .query_row(
            "SELECT rootpage, sql FROM sqlite_master WHERE type = 'table' AND name = 'messages'",
            [],
            |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?)),
        )
        .ok()
        .filter(|(_, sql)| !sql.to_ascii_uppercase().contains("WITHOUT ROWID"))
        .and_then(|(r, _)| u32::try_from(r).ok());
    let (Some(root), true) = (root, shape_ok) else {
        return Ok(false);
    };
    let Ok(db) = Db::open(file) else {
        return Ok(false);
    };
    // Topic ids to channels: a table for the small ids recorders use.
    let max_id = by_id.keys().copied().max().unwrap_or(0);
    let table: Vec<Option<usize>> = if max_id < 1 << 16 {
        let mut t = vec![None; max_id + 1];
        for (&id, &ix) in by_id {
            t[id] = Some(ix);
        }
        t
    } else {
        Vec::new()
    };
    let channel = |topic: i64| -> Option<usize> {
        let t = usize::try_from(topic).ok()?;
        if table.is_empty() {
            by_id.get(&t).copied()
        } else {
            table.get(t).copied().flatten()
        }
    };
    // A row as (channel index, timestamp, payload), or why not.
    let row = |rowid: i64, rec: &[u8]| -> Result<(usize, u64, std::ops::Range<usize>), String> {
        let (topic, ts, data) = int_int_int_blob(rec).ok_or_else(|| {
            format!("row id {rowid}: not rosbag2's id, topic_id, timestamp, data")
        })?;
        let ch = channel(topic).ok_or_else(|| {
            format!("row id {rowid}: topic_id {topic} is not in the topics table")
        })?;
        let ts =
            u64::try_from(ts).map_err(|_| format!("row id {rowid}: negative timestamp {ts}"))?;
        Ok((ch, ts, data))
    };
    // Pass 1: are the rows in timestamp order? Through the recorder's
    // `timestamp` index where there is one (a fifth of the table's bytes):
    // its rowids must rise; else through the table itself, every row
    // checked. Either way nothing is visited yet, and any doubt leaves the
    // file to SQLite.
    let index = timestamp_index(conn);
    let mut entries: Option<u64> = None;
    if let Some(iroot) = index {
        let (mut n, mut last_id, mut last_ts) = (0u64, i64::MIN, i64::MIN);
        let walk = db.scan_index(iroot, |rec| match int_int(rec) {
            Some((ts, id)) if id > last_id && ts >= last_ts => {
                (n, last_id, last_ts) = (n + 1, id, ts);
                Ok(())
            }
            _ => Err(()),
        });
        if walk.is_err() {
            return Ok(false);
        }
        entries = Some(n);
    } else {
        let mut last = 0u64;
        let first = db.scan_table(root, limit, |rowid, rec| {
            let (_, ts, _) = row(rowid, rec)?;
            if ts < last {
                return Err(format!("row id {rowid} is out of timestamp order"));
            }
            last = ts;
            Ok(())
        });
        if first.is_err() {
            return Ok(false);
        }
    }
    // Pass 2: the messages, each checked again (after an index walk this
    // is the first look at the rows: a malformed row, an unknown topic or a
    // row out of order is corruption, the index disagreeing with its table).
    let bad = |place: String, reason: String| RecordingError::CorruptDb {
        path: name.to_owned(),
        place,
        reason,
    };
    let mut dec = zstd::bulk::Decompressor::new().map_err(|source| RecordingError::Io {
        path: name.to_owned(),
        source,
    })?;
    let mut buf = Vec::new();
    let (mut rows, mut last) = (0u64, 0u64);
    let second = db.scan_table(root, limit, |rowid, rec| {
        let place = || format!("messages row id {rowid}");
        let (ch, ts, data) = row(rowid, rec).map_err(|why| bad(place(), why))?;
        if ts < last {
            return Err(bad(
                place(),
                format!("timestamp {ts} is earlier than the row before ({last}), against the timestamp index"),
            ));
        }
        (rows, last) = (rows + 1, ts);
        let ch = &channels[ch];
        let data = &rec[data];
        match payloads {
            Payloads::Plain => visit(ch, ts, data),
            Payloads::Zstd => {
                super::rosbag2::unzstd(&mut dec, &mut buf, data, limit).map_err(|e| {
                    bad(place(), format!("zstd payload on {:?}: {e}", ch.topic))
                })?;
                visit(ch, ts, &buf)
            }
        }
    });
    match second {
        Ok(()) => match entries {
            Some(n) if n != rows => Err(bad(
                "messages".into(),
                format!("{rows} rows, but the timestamp index holds {n} entries"),
            )),
            _ => Ok(true),
        },
        Err(Stop::Visit(e)) => Err(e),
        Err(Stop::Page(p)) => Err(bad(format!("messages, page {}", p.page), p.reason)),
    }
}

/// The root page of an index on `messages(timestamp)` ascending, alone and
/// not partial (rosbag2's `timestamp_idx`): its entries are (timestamp,
/// rowid) in that order.
fn timestamp_index(conn: &Connection) -> Option<u32> {
    let list: Vec<(String, i64)> = conn
        .prepare("SELECT name, partial FROM pragma_index_list('messages')")
        .ok()?
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .ok()?
        .collect::<Result<_, _>>()
        .ok()?;
    for (name, partial) in list {
        if partial != 0 {
            continue;
        }
        let cols: Vec<(String, i64, String, i64)> = conn
            .prepare("SELECT coalesce(name, ''), desc, coalesce(coll, ''), key FROM pragma_index_xinfo(?1)")
            .ok()?
            .query_map([&name], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
            .ok()?
            .collect::<Result<_, _>>()
            .ok()?;
        let keys: Vec<_> = cols.iter().filter(|c| c.3 == 1).collect();
        // The key, then the rowid (the one auxiliary column).
        let shape =
            keys.len() == 1 && keys[0].0 == "timestamp" && keys[0].1 == 0 && cols.len() == 2;
        if !shape {
            continue;
        }
        let root: i64 = conn
            .query_row(
                "SELECT rootpage FROM sqlite_master WHERE type = 'index' AND name = ?1",
                [&name],
                |r| r.get(0),
            )
            .ok()?;
        return u32::try_from(root).ok().filter(|&r| r > 0);
    }
    None
}

/// A read error of a truncated file ends the scan there (Ok); of a whole
/// file it is corruption (Err with SQLite's message).
fn cut_or(
    truncated: bool,
    summary: &mut ScanSummary,
    place: &str,
    e: rusqlite::Error,
) -> Result<(), String> {
    if truncated {
        summary.end = ScanEnd::Truncated {
            at_byte: summary.bytes,
            reason: format!("the database file is shorter than its header says; {place}: {e}"),
        };
        Ok(())
    } else {
        Err(e.to_string())
    }
}

/// Opens an untrusted database: read-only, schema untrusted, defensive.
fn open(file: &Path) -> rusqlite::Result<Connection> {
    let conn = Connection::open_with_flags(
        file,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )?;
    conn.set_db_config(DbConfig::SQLITE_DBCONFIG_TRUSTED_SCHEMA, false)?;
    conn.set_db_config(DbConfig::SQLITE_DBCONFIG_DEFENSIVE, true)?;
    // No mmap: a file cut while mapped would end the process with SIGBUS.
    conn.execute_batch("PRAGMA query_only = ON; PRAGMA cell_size_check = ON;")?;
    Ok(conn)
}

/// The columns each table must have.
const SHAPE: &[(&str, &[&str], bool)] = &[
    (
        "topics",
        &["id", "name", "type", "serialization_format"],
        true,
    ),
    ("messages", &["id", "topic_id", "timestamp", "data"], true),
    (
        "message_definitions",
        &["topic_type", "encoding", "encoded_message_definition"],
        false,
    ),
];

/// Refuses views and triggers; checks the tables' columns. Err: (place, why).
fn check_shape(conn: &Connection) -> Result<(), (String, String)> {
    let q = |e: rusqlite::Error| ("schema".to_string(), e.to_string());
    let mut stmt = conn
        .prepare("SELECT type, name FROM sqlite_master WHERE type IN ('view', 'trigger')")
        .map_err(q)?;
    let found: Vec<(String, String)> = stmt
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .map_err(q)?
        .collect::<Result<_, _>>()
        .map_err(q)?;
    if let Some((kind, name)) = found.first() {
        return Err((
            "schema".into(),
            format!("it defines a {kind} {name:?}; a rosbag2 database has none, and coworker does not read databases with views or triggers"),
        ));
    }
    for (table, want, required) in SHAPE {
        let cols = columns(conn, table).map_err(q)?;
        if cols.is_empty() {
            if *required {
                return Err((
                    "schema".into(),
                    format!("no {table} table: not a rosbag2 database"),
                ));
            }
            continue;
        }
        if let Some(miss) = want.iter().find(|c| !cols.iter().any(|h| h == *c)) {
            return Err((
                format!("table {table}"),
                format!("no column {miss} (it has {})", cols.join(", ")),
            ));
        }
    }
    Ok(())
}

fn columns(conn: &Connection, table: &str) -> rusqlite::Result<Vec<String>> {
    let mut stmt = conn.prepare("SELECT name FROM pragma_table_info(?1)")?;
    let v = stmt
        .query_map([table], |r| r.get::<_, String>(0))?
        .collect::<Result<_, _>>()?;
    Ok(v)
}

type Topics = (Vec<ChannelInfo>, HashMap<usize, usize>, Vec<String>);

/// The channels, by topic id, with their definitions: the file's own
/// `ros2msg` text, else the library's.
fn topics(conn: &Connection, name: &Path, lib: &Library) -> Result<Topics, (String, String)> {
    let q = |place: &str| {
        let place = place.to_string();
        move |e: rusqlite::Error| (place.clone(), e.to_string())
    };
    let mut defs: HashMap<String, (String, String)> = HashMap::new();
    if !columns(conn, "message_definitions")
        .map_err(q("message_definitions"))?
        .is_empty()
    {
        let mut stmt = conn
            .prepare(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions",
            )
            .map_err(q("message_definitions"))?;
        let rows = stmt
            .query_map([], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?,
                ))
            })
            .map_err(q("message_definitions"))?;
        for r in rows {
            let (ty, enc, text) = r.map_err(q("message_definitions"))?;
            defs.insert(ty, (enc, text));
        }
    }
    let mut stmt = conn
        .prepare("SELECT id, name, type, serialization_format FROM topics ORDER BY id")
        .map_err(q("topics"))?;
    let rows = stmt
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, String>(2)?,
                r.get::<_, String>(3)?,
            ))
        })
        .map_err(q("topics"))?;
    let mut channels = Vec::new();
    let mut by_id = HashMap::new();
    let mut unknown = Vec::new();
    for r in rows {
        let (id, topic, ty, format) = r.map_err(q("topics"))?;
        let ix = channels.len();
        let cid = u16::try_from(ix)
            .map_err(|_| ("topics".to_string(), "more than 65536 topics".to_string()))?;
        let own = defs
            .get(&ty)
            .filter(|(enc, text)| enc == "ros2msg" && !text.trim().is_empty())
            .map(|(_, text)| text.clone());
        let text = match own.or_else(|| lib.full_text(&ty)) {
            Some(t) => t,
            None => {
                unknown.push(format!("{topic} ({ty})"));
                String::new()
            }
        };
        let id = usize::try_from(id).map_err(|_| {
            (
                format!("topics row id {id}"),
                "a negative topic id".to_string(),
            )
        })?;
        by_id.insert(id, ix);
        channels.push(ChannelInfo {
            id: cid,
            topic,
            schema_name: ty,
            schema_encoding: "ros2msg".into(),
            schema_text: text,
            message_encoding: format,
        });
    }
    let mut warnings = Vec::new();
    if !unknown.is_empty() {
        warnings.push(format!(
            "{}: no message definition in the file or the message library for {}; add its .msg files under a [sensor] msg_paths directory to read them",
            name.display(),
            unknown.join(", ")
        ));
    }
    Ok((channels, by_id, warnings))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn make(path: &Path, extra: &str) {
        let c = Connection::open(path).expect("create");
        c.execute_batch(&format!(
            "CREATE TABLE topics (id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
             CREATE TABLE messages (id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL, data BLOB NOT NULL);
             INSERT INTO topics VALUES (1, '/n', 'std_msgs/msg/Int32', 'cdr', '');
             INSERT INTO messages VALUES (1, 1, 300, x'0001000005000000');
             INSERT INTO messages VALUES (2, 1, 100, x'00010000f9ffffff');
             {extra}"
        ))
        .expect("fill");
    }

    type Got = (Vec<(u64, Vec<u8>, String)>, ScanSummary, Vec<String>);

    fn read(p: &Path) -> Result<Got, RecordingError> {
        let mut got = Vec::new();
        let (s, w) = scan_file(
            p,
            p,
            Payloads::Plain,
            1 << 20,
            &Library::shipped(),
            |ch, t, d| {
                got.push((t, d.to_vec(), ch.schema_text.clone()));
                Ok(())
            },
        )?;
        Ok((got, s, w))
    }

    #[test]
    fn messages_come_in_timestamp_order_with_the_library_definition() {
        let d = tempfile::tempdir().expect("tmp");
        let p = d.path().join("a.db3");
        make(&p, "");
        let (got, s, w) = read(&p).expect("reads");
        assert!(w.is_empty(), "{w:?}");
        assert_eq!(s.end, ScanEnd::Complete);
        assert_eq!(got.iter().map(|g| g.0).collect::<Vec<_>>(), [100, 300]);
        assert_eq!(got[0].1, [0, 1, 0, 0, 0xf9, 0xff, 0xff, 0xff]);
        assert_eq!(got[0].2.trim(), "int32 data");
    }

    #[test]
    fn views_triggers_and_wrong_tables_are_refused() {
        let d = tempfile::tempdir().expect("tmp");
        for (i, (extra, want)) in [
            ("CREATE VIEW v AS SELECT * FROM topics;", "view \"v\""),
            (
                "CREATE TRIGGER t AFTER INSERT ON topics BEGIN DELETE FROM messages; END;",
                "trigger \"t\"",
            ),
            (
                "ALTER TABLE messages RENAME COLUMN data TO payload;",
                "no column data",
            ),
            (
                "INSERT INTO messages VALUES (3, 9, 5, x'00');",
                "topic_id 9",
            ),
        ]
        .into_iter()
        .enumerate()
        {
            let p = d.path().join(format!("{i}.db3"));
            make(&p, extra);
            let e = read(&p).expect_err(want).to_string();
            assert!(e.contains(want) && e.contains(&format!("{i}.db3")), "{e}");
        }
        let p = d.path().join("text.db3");
        std::fs::write(
            &p,
            "not a database, just some text that is longer than a header; ".repeat(4),
        )
        .expect("w");
        let e = read(&p).expect_err("text").to_string();
        assert!(e.contains("not an SQLite 3 database"), "{e}");
        // Found by the db3 fuzz target: a page size of 0 (and any that is
        // not a power of two from 512 to 65536) is not a database.
        let good = d.path().join("0.db3");
        let mut b = std::fs::read(&good).expect("read");
        for ps in [0u16, 3, 256, 1000] {
            b[16..18].copy_from_slice(&ps.to_be_bytes());
            let p = d.path().join("ps.db3");
            std::fs::write(&p, &b).expect("w");
            let e = read(&p).expect_err("page size").to_string();
            assert!(e.contains("not an SQLite 3 database"), "{ps}: {e}");
        }
    }

    /// The page reader gives exactly SQLite's rows (in order, spilled
    /// payloads joined, zstd payloads decompressed); it steps aside for rows
    /// out of timestamp order and for a topic the table lacks, before
    /// visiting anything.
    #[test]
    fn the_page_reader_matches_sqlite_and_steps_aside() {
        let d = tempfile::tempdir().expect("tmp");
        let lib = Library::shipped();
        let scan = |p: &Path, pages: bool, z: Payloads| {
            let mut got = Vec::new();
            let r = scan_file_with(p, p, z, 1 << 20, &lib, pages, |ch, t, d| {
                got.push((ch.topic.clone(), t, d.to_vec()));
                Ok(())
            });
            r.map(|_| got)
        };
        for (i, z) in [Payloads::Plain, Payloads::Zstd].into_iter().enumerate() {
            let p = d.path().join(format!("big{i}.db3"));
            let c = Connection::open(&p).expect("create");
            c.execute_batch(
                "CREATE TABLE topics (id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
                 CREATE TABLE messages (id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL, data BLOB NOT NULL);
                 CREATE INDEX timestamp_idx ON messages (timestamp ASC);
                 INSERT INTO topics VALUES (1, '/a', 'std_msgs/msg/Int32', 'cdr', '');
                 INSERT INTO topics VALUES (2, '/b', 'std_msgs/msg/String', 'cdr', '');",
            )
            .expect("schema");
            for id in 1..=2000i64 {
                let len = if id % 97 == 0 {
                    9000
                } else {
                    8 + (id as usize * 7) % 60
                };
                let raw: Vec<u8> = (0..len).map(|k| (k as i64 * 31 + id) as u8).collect();
                let blob = match z {
                    Payloads::Plain => raw,
                    Payloads::Zstd => zstd::bulk::compress(&raw, 3).expect("zstd"),
                };
                c.execute(
                    "INSERT INTO messages VALUES (?1, ?2, ?3, ?4)",
                    rusqlite::params![id, 1 + id % 2, 1_000 + id / 3, blob],
                )
                .expect("insert");
            }
            drop(c);
            let fast = scan(&p, true, z).expect("pages");
            assert_eq!(fast.len(), 2000);
            assert_eq!(fast, scan(&p, false, z).expect("sqlite"));
            let conn = open(&p).expect("open");
            let (channels, by_id, _) = topics(&conn, &p, &lib).expect("topics");
            let mut n = 0;
            let took = scan_pages(
                &conn,
                &p,
                &p,
                z,
                1 << 20,
                &channels,
                &by_id,
                &mut |_, _, _| {
                    n += 1;
                    Ok(())
                },
            )
            .expect("scan");
            assert!(took && n == 2000, "{took} {n}");
            // Edited copies, with the timestamp index and without it (the
            // first walk then reads the table): a row out of order always
            // leaves the file to SQLite before anything is visited; a row
            // on an unknown topic does so without the index, and with it is
            // found by the streaming walk, an error naming the row, as
            // SQLite's own read reports it.
            for (k, (sql, index)) in [
                ("UPDATE messages SET timestamp = 5 WHERE id = 1500", true),
                ("UPDATE messages SET timestamp = 5 WHERE id = 1500", false),
                ("UPDATE messages SET topic_id = 9 WHERE id = 7", false),
                ("UPDATE messages SET topic_id = 9 WHERE id = 7", true),
            ]
            .into_iter()
            .enumerate()
            {
                let q = d.path().join(format!("edit{i}{k}.db3"));
                std::fs::copy(&p, &q).expect("copy");
                let c = Connection::open(&q).expect("edit");
                c.execute_batch(sql).expect("edit");
                if !index {
                    c.execute_batch("DROP INDEX timestamp_idx").expect("drop");
                }
                drop(c);
                let conn = open(&q).expect("open");
                assert_eq!(timestamp_index(&conn).is_some(), index);
                let mut n = 0;
                let took = scan_pages(
                    &conn,
                    &q,
                    &q,
                    z,
                    1 << 20,
                    &channels,
                    &by_id,
                    &mut |_, _, _| {
                        n += 1;
                        Ok(())
                    },
                );
                let slow = scan(&q, false, z);
                let both = scan(&q, true, z);
                if sql.contains("topic_id") && index {
                    let e = took.expect_err("unknown topic").to_string();
                    assert!(e.contains("topic_id 9") && e.contains("row id 7"), "{e}");
                    assert!(n == 6, "the rows before it were visited: {n}");
                    for r in [slow, both] {
                        let e = r.expect_err("unknown topic").to_string();
                        assert!(e.contains("topic_id 9") && e.contains("row id 7"), "{e}");
                    }
                } else {
                    assert!(!took.expect("scan") && n == 0, "{sql}: {n}");
                    assert_eq!(format!("{slow:?}"), format!("{both:?}"), "{sql}");
                }
            }
        }
    }
}
