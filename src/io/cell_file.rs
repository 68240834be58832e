//! Reading the cell file (`cell.toml`): parse errors and check errors both name
//! the file (and the line or key).

use crate::cell::{Cell, CellError, CellParams};
use std::path::{Path, PathBuf};

/// Why a cell file could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CellFileError {
    /// The file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The TOML does not parse or has unknown keys.
    #[error("{}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A value failed its check.
    #[error("{}: {source}", path.display())]
    Check {
        /// The file.
        path: PathBuf,
        /// The failed check, naming the key.
        source: CellError,
    },
}

/// Parses cell TOML text (for files and tests).
pub fn parse(text: &str, path: &Path) -> Result<Cell, CellFileError> {
    // `worker` (a message path) replaces `worker_topic`: a file that sets
    // both is ambiguous.
    if let Ok(t) = text.parse::<toml::Table>() {
        let sensor = t.get("sensor").and_then(toml::Value::as_table);
        if sensor.is_some_and(|s| s.contains_key("worker") && s.contains_key("worker_topic")) {
            return Err(CellFileError::Parse {
                path: path.to_owned(),
                message: "[sensor] sets both `worker` (a message path) and `worker_topic`; keep one (`worker` names the topic itself)".into(),
            });
        }
    }
    let mut params: CellParams = toml::from_str(text).map_err(|e| CellFileError::Parse {
        path: path.to_owned(),
        message: e.to_string().trim_end().to_owned(),
    })?;
    // Message definition directories are relative to the cell file.
    let dir = path.parent().unwrap_or(Path::new(""));
    for p in &mut params.sensor.msg_paths {
        if p.is_relative() {
            *p = dir.join(&*p);
        }
    }
    params.check().map_err(|source| CellFileError::Check {
        path: path.to_owned(),
        source,
    })
}

/// Reads and checks a cell file.
pub fn load(path: &Path) -> Result<Cell, CellFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| CellFileError::Io {
        path: path.to_owned(),
        source,
    })?;
    static PARSED: crate::io::memo::Memo<Cell> = crate::io::memo::Memo::new();
    PARSED.get_or(path, &text, 0, || parse(&text, path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_file_and_key() {
        let p = Path::new("cells/x.toml");
        let e = parse("[planner]\nw = -3.0\n", p).expect_err("w < 0");
        let m = e.to_string();
        assert!(m.starts_with("cells/x.toml: `planner.w`"), "{m}");
        let e = parse(
            "[sensor]\nworker = \"/people.people[:].position\"\nworker_topic = \"/w\"\n",
            p,
        )
        .expect_err("both");
        assert!(e.to_string().contains("`worker`") && e.to_string().contains("`worker_topic`"));
        let e = parse("[sensor]\nworker = \"people.x\"\n", p).expect_err("bad path");
        assert!(e.to_string().contains("`sensor.worker`"), "{e}");
        let e = parse("[sensor]\nperson_id = \".id\"\n", p).expect_err("no worker");
        assert!(e.to_string().contains("`sensor.person_id`"), "{e}");
        let e = parse("[planner]\nww = 3.0\n", p).expect_err("typo");
        let m = e.to_string();
        assert!(
            m.contains("cells/x.toml") && m.contains("ww") && m.contains("line 2"),
            "{m}"
        );
    }
}
