//! Small text files parsed once per process: the dataset manifest and the
//! cell file, which `run` hands to each of its ~85 prediction and
//! simulation units by path, were parsed again by every unit (1.3 % of the
//! main job's time in TOML parsing).
//!
//! An entry is keyed by the file's path, its whole text and a tag for any
//! option the parse depends on, so a file changed between two reads is
//! parsed again; only successful parses are kept, so every error is
//! produced (and names its file) as before. The file is still read each
//! time: the text is the key.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Entries kept; the oldest is dropped first.
const CAPACITY: usize = 8;

/// Parses remembered by (path, text, tag).
pub struct Memo<T> {
    entries: Mutex<Vec<(PathBuf, String, u64, T)>>,
}

impl<T: Clone> Memo<T> {
    /// Empty.
    pub const fn new() -> Self {
        Self {
            entries: Mutex::new(Vec::new()),
        }
    }

    /// The remembered parse of `text` from `path` with option `tag`, or
    /// `parse()` (remembered when it succeeds).
    pub fn get_or<E>(
        &self,
        path: &Path,
        text: &str,
        tag: u64,
        parse: impl FnOnce() -> Result<T, E>,
    ) -> Result<T, E> {
        let hit = self.lock().iter().find_map(|(p, t, g, v)| {
            (p.as_path() == path && t == text && *g == tag).then(|| v.clone())
        });
        if let Some(v) = hit {
            return Ok(v);
        }
        // Parsed outside the lock: two units may parse the same file at
        // once; both get the same value.
        let v = parse()?;
        let mut e = self.lock();
        if !e
            .iter()
            .any(|(p, t, g, _)| p.as_path() == path && t == text && *g == tag)
        {
            if e.len() == CAPACITY {
                e.remove(0);
            }
            e.push((path.to_owned(), text.to_owned(), tag, v.clone()));
        }
        Ok(v)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<(PathBuf, String, u64, T)>> {
        // A panic elsewhere while holding the lock leaves the list whole.
        self.entries.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl<T: Clone> Default for Memo<T> {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_once_per_path_text_and_tag_and_keeps_no_error() {
        let m: Memo<usize> = Memo::new();
        let calls = std::cell::Cell::new(0);
        let parse = |s: &str| {
            calls.set(calls.get() + 1);
            s.parse::<usize>().map_err(|e| e.to_string())
        };
        let (a, b) = (Path::new("a.toml"), Path::new("b.toml"));
        assert_eq!(m.get_or(a, "1", 0, || parse("1")), Ok(1));
        assert_eq!(m.get_or(a, "1", 0, || parse("1")), Ok(1));
        assert_eq!(calls.get(), 1);
        // Another text, path or tag is another parse.
        assert_eq!(m.get_or(a, "2", 0, || parse("2")), Ok(2));
        assert_eq!(m.get_or(b, "1", 0, || parse("1")), Ok(1));
        assert_eq!(m.get_or(a, "1", 1, || parse("1")), Ok(1));
        assert_eq!(calls.get(), 4);
        // Errors are not remembered: each read reports its own.
        assert!(m.get_or(a, "x", 0, || parse("x")).is_err());
        assert!(m.get_or(a, "x", 0, || parse("x")).is_err());
        assert_eq!(calls.get(), 6);
        // At most CAPACITY entries: the oldest goes first.
        for i in 0..CAPACITY {
            let t = (10 + i).to_string();
            assert_eq!(m.get_or(b, &t, 0, || parse(&t)), Ok(10 + i));
        }
        assert_eq!(m.lock().len(), CAPACITY);
        let before = calls.get();
        assert_eq!(m.get_or(a, "1", 0, || parse("1")), Ok(1));
        assert_eq!(calls.get(), before + 1, "evicted");
    }
}
