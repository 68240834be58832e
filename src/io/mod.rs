//! All file I/O: recordings in (MCAP, rosbag2, CSV), CDR codecs, the rosbag2
//! writer, the dataset manifest, the cell file and atomic writes.

pub mod atomic;
pub mod cdr;
pub mod cell_file;
pub mod csv_track;
pub mod db3;
pub mod manifest;
pub mod mcap_scan;
pub mod memo;
pub mod model_file;
pub mod msg;
pub mod panic_guard;
pub mod people;
pub mod recording;
pub mod robot;
pub mod rosbag1;
pub mod rosbag2;
pub mod sqlite_pages;
pub mod table;
pub mod tf;
pub mod thrift_check;
pub mod untrusted;
pub mod viz_mcap;

use std::path::PathBuf;

/// Why a recording could not be read. Every variant names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordingError {
    /// The file or directory could not be opened or read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is empty.
    #[error("{}: the file is empty", path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// The file does not start with the MCAP magic.
    #[error("{}: not an MCAP file (missing MCAP magic); coworker reads .mcap files, rosbag2 directories and .csv tracker exports", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// The MCAP structure is broken before its end.
    #[error("{}: corrupt MCAP in the record read up to byte {offset}: {reason}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Bytes read when the problem was found.
        offset: u64,
        /// What the reader reported.
        reason: String,
    },
    /// A ROS 1 bag is broken before its end.
    #[error("{}: corrupt ROS 1 bag in the record at byte {offset}: {reason}", path.display())]
    CorruptBag {
        /// The file.
        path: PathBuf,
        /// Where the record starts.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// A rosbag2 sqlite3 database cannot be read (or is not one).
    #[error("{}: unreadable rosbag2 sqlite3 database ({place}): {reason}", path.display())]
    CorruptDb {
        /// The file.
        path: PathBuf,
        /// The table and row, or the step, where it failed.
        place: String,
        /// What SQLite or the shape check reported.
        reason: String,
    },
    /// The header profile is not ROS 2.
    #[error("{}: MCAP profile is {profile:?}, expected \"ros2\" (CDR-encoded ROS 2 messages)", path.display())]
    Profile {
        /// The file.
        path: PathBuf,
        /// The profile found.
        profile: String,
    },
    /// The requested topic is not in the recording.
    #[error("{}: no topic {topic:?}; topics present: {available}; set sensor.worker_topic in the cell file or pass --topic", path.display())]
    TopicMissing {
        /// The file.
        path: PathBuf,
        /// The topic asked for.
        topic: String,
        /// Comma-separated topics present.
        available: String,
    },
    /// The topic has a type coworker cannot use as asked.
    #[error("{}: topic {topic:?} has type {found:?} (encoding {encoding:?}), expected {expected}", path.display())]
    WrongType {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Its schema name.
        found: String,
        /// Its message encoding.
        encoding: String,
        /// What was expected.
        expected: String,
    },
    /// The schema's definition does not match the type name it declares.
    #[error("{}: topic {topic:?} declares type {type_name:?} but its ros2msg schema {detail}", path.display())]
    SchemaMismatch {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The declared type name.
        type_name: String,
        /// Top-level fields found and expected.
        detail: String,
    },
    /// A channel's definition or the message paths do not fit.
    #[error("{}: channel {topic:?} ({type_name}): {source}", path.display())]
    Channel {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The channel's type.
        type_name: String,
        /// The definition or path error, with its place.
        source: Box<msg::ExtractError>,
    },
    /// A message does not decode by its channel's definition.
    #[error("{}: message {index} on {topic:?} (log time {log_time_ns} ns): {source}", path.display())]
    BadDynamic {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Index of the message on its topic (0-based).
        index: usize,
        /// Its log time, ns.
        log_time_ns: u64,
        /// The decoding error.
        source: Box<msg::decode::DecodeError>,
    },
    /// The worker cannot be told apart from the other people.
    #[error("{}: {reason}", path.display())]
    Person {
        /// The file.
        path: PathBuf,
        /// What is wrong and what to pass.
        reason: String,
    },
    /// A message does not decode as its declared type.
    #[error("{}: message {index} on {topic:?} (log time {log_time_ns} ns): {source}", path.display())]
    BadMessage {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Index of the message on its topic (0-based).
        index: usize,
        /// Its log time, ns.
        log_time_ns: u64,
        /// The decoding error.
        source: cdr::CdrError,
    },
    /// rosbag2 `metadata.yaml` is unreadable or unsupported.
    #[error("{}: {reason}", path.display())]
    Metadata {
        /// The metadata file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A CSV tracker export is malformed.
    #[error("{}:{line}: {reason}", path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// What is wrong.
        reason: String,
    },
    /// The path is none of the supported kinds.
    #[error("{}: {reason}", path.display())]
    Unsupported {
        /// The path.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}
