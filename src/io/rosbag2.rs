//! rosbag2 directories with MCAP or sqlite3 storage: `metadata.yaml`
//! (versions 4-9), `compression_mode` none, `file` (each file
//! `*.mcap.zstd` / `*.db3.zstd`, one zstd stream) and `message` (each
//! payload its own zstd frame), and the writer coworker uses for its own bags.

use super::atomic;
use super::mcap_scan::{scan, ChannelInfo, ScanSummary};
use super::untrusted::{check_relative, resolve_inside, PathPolicy};
use super::RecordingError;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Compression of a rosbag2 bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// None (MCAP chunks may still be compressed).
    None,
    /// Whole files compressed with zstd.
    File,
    /// Each message payload compressed with zstd.
    Message,
}

/// The storage plugin of a bag's data files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Storage {
    /// `mcap`.
    Mcap,
    /// `sqlite3` (`*.db3`).
    Sqlite3,
}

/// A bag directory's data files, as [`bag_files`] finds them.
#[derive(Debug, Clone, PartialEq)]
pub struct BagFiles {
    /// Data files in order.
    pub files: Vec<PathBuf>,
    /// Their compression.
    pub compression: Compression,
    /// Their storage.
    pub storage: Storage,
    /// What the reader had to guess (no metadata.yaml).
    pub warnings: Vec<String>,
}

/// What coworker uses from `metadata.yaml`.
#[derive(Debug, Clone, PartialEq)]
pub struct Metadata {
    /// rosbag2 metadata version.
    pub version: u32,
    /// Storage plugin (`mcap` or `sqlite3`).
    pub storage_identifier: String,
    /// The same, parsed.
    pub storage: Storage,
    /// Data files relative to the bag directory.
    pub relative_file_paths: Vec<String>,
    /// Compression mode.
    pub compression: Compression,
}

#[derive(Deserialize)]
struct Top {
    rosbag2_bagfile_information: Info,
}

#[derive(Deserialize)]
struct Info {
    version: u32,
    storage_identifier: String,
    #[serde(default)]
    relative_file_paths: Vec<String>,
    #[serde(default)]
    compression_format: Option<String>,
    #[serde(default)]
    compression_mode: Option<String>,
}

/// Parses `metadata.yaml` text; data file paths must stay inside the bag.
pub fn parse_metadata(text: &str, path: &Path) -> Result<Metadata, RecordingError> {
    parse_metadata_with(text, path, PathPolicy::default())
}

/// [`parse_metadata`] under a path policy (`--allow-outside-paths`).
pub fn parse_metadata_with(
    text: &str,
    path: &Path,
    policy: PathPolicy,
) -> Result<Metadata, RecordingError> {
    let meta = |reason: String| RecordingError::Metadata {
        path: path.to_owned(),
        reason,
    };
    let top: Top =
        serde_yaml::from_str(text).map_err(|e| meta(format!("not rosbag2 metadata: {e}")))?;
    let info = top.rosbag2_bagfile_information;
    let storage = match info.storage_identifier.as_str() {
        "mcap" => Storage::Mcap,
        "sqlite3" => Storage::Sqlite3,
        other => {
            return Err(meta(format!(
                "storage {other:?} is not supported; coworker reads mcap and sqlite3 storage"
            )))
        }
    };
    let format = info.compression_format.unwrap_or_default();
    let mode = info.compression_mode.unwrap_or_default();
    let compression = match (mode.to_ascii_lowercase().as_str(), format.as_str()) {
        ("" | "none", _) => Compression::None,
        ("file", "zstd") => Compression::File,
        ("message", "zstd") => Compression::Message,
        (m, f) => {
            return Err(meta(format!(
                "compression mode {m:?} with format {f:?} is not supported (zstd file/message are)"
            )))
        }
    };
    if info.relative_file_paths.is_empty() {
        return Err(meta("no relative_file_paths".into()));
    }
    if !policy.allow_outside {
        for f in &info.relative_file_paths {
            if let Err(why) = check_relative(f) {
                return Err(meta(format!(
                    "file path {f:?} leaves the bag directory: {why} (pass --allow-outside-paths to read it anyway)"
                )));
            }
        }
    }
    Ok(Metadata {
        version: info.version,
        storage_identifier: info.storage_identifier,
        storage,
        relative_file_paths: info.relative_file_paths,
        compression,
    })
}

/// A bag directory's data files and how they are compressed. A directory with
/// no `metadata.yaml` (a recorder killed before writing it) falls back to its
/// `*.mcap` (else `*.db3`) files in name order, with a warning.
pub fn bag_files(dir: &Path) -> Result<BagFiles, RecordingError> {
    bag_files_with(dir, PathPolicy::default())
}

/// [`bag_files`] under a path policy: by default every data file must
/// resolve inside the bag directory (symlinks followed).
pub fn bag_files_with(dir: &Path, policy: PathPolicy) -> Result<BagFiles, RecordingError> {
    let meta_path = dir.join("metadata.yaml");
    let mut warnings = Vec::new();
    if meta_path.is_file() {
        let text = std::fs::read_to_string(&meta_path).map_err(|source| RecordingError::Io {
            path: meta_path.clone(),
            source,
        })?;
        let m = parse_metadata_with(&text, &meta_path, policy)?;
        let files = m
            .relative_file_paths
            .iter()
            .map(|f| {
                resolve_inside(dir, f, policy).map_err(|e| RecordingError::Metadata {
                    path: meta_path.clone(),
                    reason: e.to_string(),
                })
            })
            .collect::<Result<_, _>>()?;
        return Ok(BagFiles {
            files,
            compression: m.compression,
            storage: m.storage,
            warnings,
        });
    }
    let rd = std::fs::read_dir(dir).map_err(|source| RecordingError::Io {
        path: dir.to_owned(),
        source,
    })?;
    let all: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
    let of = |ext: &str| {
        let mut v: Vec<PathBuf> = all
            .iter()
            .filter(|p| p.extension().is_some_and(|e| e == ext))
            .cloned()
            .collect();
        v.sort();
        v
    };
    let (files, storage, ext) = match (of("mcap"), of("db3")) {
        (m, _) if !m.is_empty() => (m, Storage::Mcap, "mcap"),
        (_, d) if !d.is_empty() => (d, Storage::Sqlite3, "db3"),
        _ => {
            return Err(RecordingError::Unsupported {
                path: dir.to_owned(),
                reason: "directory has neither metadata.yaml nor .mcap or .db3 files".into(),
            })
        }
    };
    warnings.push(format!(
        "{}: no metadata.yaml (recorder stopped early?); reading {} .{ext} file(s) in name order",
        dir.display(),
        files.len()
    ));
    Ok(BagFiles {
        files,
        compression: Compression::None,
        storage,
        warnings,
    })
}

/// Scans one data file of a bag, undoing file or message compression.
pub fn scan_file(
    file: &Path,
    compression: Compression,
    limit: usize,
    mut visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<ScanSummary, RecordingError> {
    let f = File::open(file).map_err(|source| RecordingError::Io {
        path: file.to_owned(),
        source,
    })?;
    match compression {
        Compression::None => scan(f, file, limit, visit),
        Compression::File => {
            let dec = zstd::stream::read::Decoder::new(f).map_err(|source| RecordingError::Io {
                path: file.to_owned(),
                source,
            })?;
            scan(dec, file, limit, visit)
        }
        Compression::Message => {
            let mut buf = Vec::new();
            let mut dec = zstd::bulk::Decompressor::new().map_err(|source| RecordingError::Io {
                path: file.to_owned(),
                source,
            })?;
            scan(f, file, limit, |ch, t, payload| {
                unzstd(&mut dec, &mut buf, payload, limit).map_err(|e| {
                    RecordingError::Corrupt {
                        path: file.to_owned(),
                        offset: 0,
                        reason: format!("message on {:?} at log time {t} ns: zstd: {e}", ch.topic),
                    }
                })?;
                visit(ch, t, &buf)
            })
        }
    }
}

/// Decompresses one zstd-framed payload into `buf` (cleared first), at most
/// `limit` bytes.
pub fn unzstd(
    dec: &mut zstd::bulk::Decompressor<'_>,
    buf: &mut Vec<u8>,
    payload: &[u8],
    limit: usize,
) -> std::io::Result<()> {
    buf.clear();
    // The frame records its content size; cap it by the record limit.
    let size = zstd::zstd_safe::get_frame_content_size(payload)
        .ok()
        .flatten()
        .unwrap_or(limit as u64)
        .min(limit as u64) as usize;
    buf.reserve(size);
    dec.decompress_to_buffer(payload, buf).map(|_| ())
}

/// Scans one sqlite3 data file of a bag, undoing file or message
/// compression (a `*.db3.zstd` file is decompressed to a temporary file
/// first: SQLite needs random access). Returns the summary and warnings.
pub fn scan_db3(
    file: &Path,
    compression: Compression,
    limit: usize,
    lib: &super::msg::library::Library,
    visit: impl FnMut(&ChannelInfo, u64, &[u8]) -> Result<(), RecordingError>,
) -> Result<(ScanSummary, Vec<String>), RecordingError> {
    use super::db3::{scan_file, Payloads};
    match compression {
        Compression::None => scan_file(file, file, Payloads::Plain, limit, lib, visit),
        Compression::Message => scan_file(file, file, Payloads::Zstd, limit, lib, visit),
        Compression::File => {
            let io = |source| RecordingError::Io {
                path: file.to_owned(),
                source,
            };
            let tmp = TempFile::new("db3");
            let f = File::open(file).map_err(io)?;
            let mut dec = zstd::stream::read::Decoder::new(f).map_err(io)?;
            let mut out = File::create(&tmp.0).map_err(|source| RecordingError::Io {
                path: tmp.0.clone(),
                source,
            })?;
            std::io::copy(&mut dec, &mut out).map_err(|e| RecordingError::CorruptDb {
                path: file.to_owned(),
                place: "zstd file compression".into(),
                reason: e.to_string(),
            })?;
            drop(out);
            scan_file(&tmp.0, file, Payloads::Plain, limit, lib, visit)
        }
    }
}

/// A temporary file, removed when dropped.
pub(crate) struct TempFile(pub(crate) PathBuf);

impl TempFile {
    pub(crate) fn new(ext: &str) -> Self {
        static N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Self(std::env::temp_dir().join(format!("coworker-{}-{n}.{ext}", std::process::id())))
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// One topic to declare in a bag written by coworker.
#[derive(Debug, Clone)]
pub struct TopicSpec {
    /// Topic name.
    pub name: String,
    /// ROS 2 type name.
    pub type_name: String,
    /// `ros2msg` definition text.
    pub definition: String,
}

/// Writes a rosbag2 directory (metadata.yaml version 9 + one zstd-chunked MCAP
/// file) atomically: everything goes to a temporary sibling directory that is
/// renamed into place at the end. `messages` is (topic index, log time ns, CDR payload).
pub fn write_bag(
    dir: &Path,
    topics: &[TopicSpec],
    messages: &[(usize, u64, Vec<u8>)],
) -> Result<(), RecordingError> {
    let io = |path: &Path, source: std::io::Error| RecordingError::Io {
        path: path.to_owned(),
        source,
    };
    let mcap_err = |path: &Path, e: mcap::McapError| RecordingError::Corrupt {
        path: path.to_owned(),
        offset: 0,
        reason: format!("writing: {e}"),
    };
    let name = dir
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| RecordingError::Unsupported {
            path: dir.to_owned(),
            reason: "bag directory needs a UTF-8 name".into(),
        })?
        .to_owned();
    let tmp = atomic::TempDir::new_beside(dir).map_err(|e| io(dir, e))?;
    let file_name = format!("{name}_0.mcap");
    let mcap_path = tmp.path().join(&file_name);
    let f = File::create(&mcap_path).map_err(|e| io(&mcap_path, e))?;
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .library(crate::WRITTEN_BY)
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(768 * 1024))
        .create(BufWriter::new(f))
        .map_err(|e| mcap_err(&mcap_path, e))?;
    let mut ids = Vec::with_capacity(topics.len());
    for t in topics {
        let sid = w
            .add_schema(&t.type_name, "ros2msg", t.definition.as_bytes())
            .map_err(|e| mcap_err(&mcap_path, e))?;
        let mut meta = BTreeMap::new();
        meta.insert("offered_qos_profiles".to_string(), String::new());
        let cid = w
            .add_channel(sid, &t.name, "cdr", &meta)
            .map_err(|e| mcap_err(&mcap_path, e))?;
        ids.push(cid);
    }
    let mut counts = vec![0u64; topics.len()];
    let (mut t_min, mut t_max) = (u64::MAX, 0u64);
    for (seq, (ti, t, data)) in messages.iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: ids[*ti],
            sequence: seq as u32,
            log_time: *t,
            publish_time: *t,
        };
        w.write_to_known_channel(&header, data)
            .map_err(|e| mcap_err(&mcap_path, e))?;
        counts[*ti] += 1;
        t_min = t_min.min(*t);
        t_max = t_max.max(*t);
    }
    w.finish().map_err(|e| mcap_err(&mcap_path, e))?;
    drop(w);
    if messages.is_empty() {
        t_min = 0;
    }
    let mut y = String::new();
    let total: u64 = counts.iter().sum();
    let dur = t_max.saturating_sub(t_min);
    // Formatting into a String cannot fail.
    let _ = write!(
        y,
        "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  duration:\n    nanoseconds: {dur}\n  starting_time:\n    nanoseconds_since_epoch: {t_min}\n  message_count: {total}\n  topics_with_message_count:\n"
    );
    for (t, c) in topics.iter().zip(&counts) {
        let _ = write!(
            y,
            "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles: []\n        type_description_hash: \"\"\n      message_count: {c}\n",
            t.name, t.type_name
        );
    }
    let _ = write!(
        y,
        "  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n    - {file_name}\n  files:\n    - path: {file_name}\n      starting_time:\n        nanoseconds_since_epoch: {t_min}\n      duration:\n        nanoseconds: {dur}\n      message_count: {total}\n  custom_data: ~\n  ros_distro: \"\"\n"
    );
    let meta_path = tmp.path().join("metadata.yaml");
    std::fs::write(&meta_path, y).map_err(|e| io(&meta_path, e))?;
    tmp.persist(dir).map_err(|e| io(dir, e))?;
    Ok(())
}
