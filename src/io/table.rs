//! Tables coworker writes: Parquet (polars, zstd, with the file's `format`,
//! `schema_version`, `written_by` and `provenance` in the Parquet key-value
//! metadata) and CSV. Writes are atomic; readers probe the format first.

use super::atomic;
use polars::prelude::*;
use std::path::{Path, PathBuf};

/// Key-value metadata keys.
pub const KEY_FORMAT: &str = "coworker.format";
/// Schema version key.
pub const KEY_SCHEMA_VERSION: &str = "coworker.schema_version";
/// Writer key.
pub const KEY_WRITTEN_BY: &str = "coworker.written_by";
/// Provenance (JSON) key.
pub const KEY_PROVENANCE: &str = "coworker.provenance";

/// Why a table could not be written or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TableError {
    /// I/O.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// polars failed.
    #[error("{}: {message}", path.display())]
    Polars {
        /// The file.
        path: PathBuf,
        /// What polars said.
        message: String,
    },
    /// A file of another kind or a newer schema.
    #[error("{}: {reason}", path.display())]
    Version {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// Writes `columns` as a Parquet file with coworker's metadata, atomically.
pub fn write_parquet(
    path: &Path,
    columns: Vec<Column>,
    format: &str,
    schema_version: u32,
    provenance_json: &str,
) -> Result<(), TableError> {
    let pe = |e: PolarsError| TableError::Polars {
        path: path.to_owned(),
        message: e.to_string(),
    };
    let height = columns.first().map(|c| c.len()).unwrap_or(0);
    let mut df = DataFrame::new(height, columns).map_err(pe)?;
    let kv = KeyValueMetadata::from_static(vec![
        (KEY_FORMAT.into(), format.into()),
        (KEY_SCHEMA_VERSION.into(), schema_version.to_string()),
        (KEY_WRITTEN_BY.into(), crate::WRITTEN_BY.into()),
        (KEY_PROVENANCE.into(), provenance_json.into()),
    ]);
    let mut buf: Vec<u8> = Vec::new();
    ParquetWriter::new(&mut buf)
        .with_compression(ParquetCompression::Zstd(None))
        .with_key_value_metadata(Some(kv))
        .set_parallel(false)
        .finish(&mut df)
        .map_err(pe)?;
    atomic::write_file(path, &buf).map_err(|source| TableError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Reads a Parquet table written by coworker, refusing another format or a
/// newer schema. polars' reader panics on some corrupt metadata; that panic
/// is caught and reported as a corrupt file.
pub fn read_parquet(
    path: &Path,
    format: &str,
    max_schema_version: u32,
) -> Result<DataFrame, TableError> {
    super::panic_guard::catch(|| read_parquet_unguarded(path, format, max_schema_version))
        .unwrap_or_else(|panic| {
            Err(TableError::Polars {
                path: path.to_owned(),
                message: format!("corrupt Parquet file (the reader failed: {panic})"),
            })
        })
}

fn read_parquet_unguarded(
    path: &Path,
    format: &str,
    max_schema_version: u32,
) -> Result<DataFrame, TableError> {
    let pe = |e: PolarsError| TableError::Polars {
        path: path.to_owned(),
        message: e.to_string(),
    };
    // Bounds-check the footer before polars reads it (see thrift_check).
    let file = {
        use std::io::{Read, Seek, SeekFrom};
        let io = |source| TableError::Io {
            path: path.to_owned(),
            source,
        };
        let mut f = std::fs::File::open(path).map_err(io)?;
        let n = f.seek(SeekFrom::End(0)).map_err(io)?;
        let corrupt = |message: String| TableError::Polars {
            path: path.to_owned(),
            message,
        };
        let mut tail = [0u8; 8];
        if n >= 8 {
            f.seek(SeekFrom::End(-8)).map_err(io)?;
            f.read_exact(&mut tail).map_err(io)?;
        }
        let len = super::thrift_check::footer_len(n, &tail).map_err(corrupt)?;
        let mut meta = vec![0u8; len as usize];
        f.seek(SeekFrom::End(-8 - len as i64)).map_err(io)?;
        f.read_exact(&mut meta).map_err(io)?;
        super::thrift_check::check_footer(&meta).map_err(corrupt)?;
        f.seek(SeekFrom::Start(0)).map_err(io)?;
        f
    };
    // One thread: a panic (caught above) stays on the caller's thread.
    let mut reader = ParquetReader::new(file).read_parallel(ParallelStrategy::None);
    let md = reader.get_metadata().map_err(pe)?;
    let kv: Vec<(String, String)> = md
        .key_value_metadata()
        .as_ref()
        .map(|v| {
            v.iter()
                .map(|k| (k.key.clone(), k.value.clone().unwrap_or_default()))
                .collect()
        })
        .unwrap_or_default();
    let get = |k: &str| kv.iter().find(|(a, _)| a == k).map(|(_, v)| v.clone());
    let found = get(KEY_FORMAT).unwrap_or_default();
    if found != format {
        return Err(TableError::Version {
            path: path.to_owned(),
            reason: format!("format is {found:?}, expected {format:?}"),
        });
    }
    let v: u32 = get(KEY_SCHEMA_VERSION)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    if v > max_schema_version {
        return Err(TableError::Version {
            path: path.to_owned(),
            reason: format!("schema_version {v} is newer than this coworker reads ({max_schema_version}); upgrade coworker"),
        });
    }
    if v < 1 {
        return Err(TableError::Version {
            path: path.to_owned(),
            reason: format!("{KEY_SCHEMA_VERSION} is missing or 0: written before schema 1, the oldest this coworker reads, and no migration exists from it"),
        });
    }
    reader.finish().map_err(pe)
}

/// Writes CSV text atomically.
pub fn write_csv(path: &Path, header: &[&str], rows: &[Vec<String>]) -> Result<(), TableError> {
    let mut s = header.join(",");
    s.push('\n');
    for r in rows {
        s.push_str(&r.join(","));
        s.push('\n');
    }
    atomic::write_file(path, s.as_bytes()).map_err(|source| TableError::Io {
        path: path.to_owned(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parquet_round_trip_with_metadata_and_probe() {
        let d = tempfile::tempdir().expect("tmp");
        let p = d.path().join("t.parquet");
        let cols = vec![
            Column::new("a".into(), &[0.1f64, 1e-300, f64::MAX]),
            Column::new("b".into(), &[Some(1u32), None, Some(3)]),
        ];
        write_parquet(&p, cols, "coworker.test", 1, "{}").expect("write");
        let df = read_parquet(&p, "coworker.test", 1).expect("read");
        assert_eq!(df.height(), 3);
        let ca = df.column("a").expect("a").f64().expect("f64").clone();
        let a: Vec<Option<f64>> = (0..3).map(|i| ca.get(i)).collect();
        assert_eq!(a, vec![Some(0.1), Some(1e-300), Some(f64::MAX)]);
        let e = read_parquet(&p, "coworker.trajectory", 1).expect_err("kind");
        assert!(
            e.to_string().contains("coworker.test") && e.to_string().contains("t.parquet"),
            "{e}"
        );
        write_parquet(
            &p,
            vec![Column::new("a".into(), &[1.0f64])],
            "coworker.test",
            9,
            "{}",
        )
        .expect("write");
        let e = read_parquet(&p, "coworker.test", 1).expect_err("newer");
        assert!(e.to_string().contains("newer"), "{e}");
    }
}
