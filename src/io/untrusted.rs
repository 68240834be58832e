//! Names and paths that come from datasets and recordings are data, never
//! path components or markup, unless checked here first.
//!
//! - [`check_id`]: participant ids (and any other name that becomes a
//!   directory name or a hive partition key) are restricted to
//!   [`ID_RULE`]: ASCII letters, digits, `_` and `-`, 1 to 64 characters.
//! - [`resolve_inside`]: a relative path read from a file (a manifest's trial
//!   path, a bag's `relative_file_paths`) must stay inside its base
//!   directory: no absolute path, no `..`, and no symlink whose target leaves
//!   the base. [`PathPolicy::allow_outside`] (the CLI's
//!   `--allow-outside-paths`) lifts the rule for a user who means it.
//! - [`out_path`]: the one way output paths are built under a run's output
//!   directory: every component is checked, so the result is inside.
//!
//! The HTML and CSV side (escaping, ids, formula cells) is in
//! `crate::report::html`.

use std::path::{Component, Path, PathBuf};

/// The documented rule for ids, as shown in error messages.
pub const ID_RULE: &str = "[A-Za-z0-9_-]{1,64}";
/// The longest id, characters.
pub const ID_MAX: usize = 64;

/// Checks an id against [`ID_RULE`]; the error says what is wrong.
pub fn check_id(s: &str) -> Result<(), String> {
    if s.is_empty() {
        return Err(format!("is empty; ids match {ID_RULE}"));
    }
    if s.len() > ID_MAX {
        return Err(format!("is {} bytes long; ids match {ID_RULE}", s.len()));
    }
    if let Some(c) = s
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
    {
        return Err(format!("{s:?} contains {c:?}; ids match {ID_RULE}"));
    }
    Ok(())
}

/// Whether outside paths are allowed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PathPolicy {
    /// Allow `..`, absolute paths and symlinks that leave the base directory.
    pub allow_outside: bool,
}

/// Why a path was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PathError {
    /// A path read from a file leaves its base directory.
    #[error("path {path:?} leaves {}: {reason} (pass --allow-outside-paths to read it anyway)", base.display())]
    Outside {
        /// The path as written.
        path: String,
        /// The directory it must stay in.
        base: PathBuf,
        /// How it leaves.
        reason: String,
    },
    /// An output path component that is not a plain name.
    #[error("output name {part:?} is not a plain file or directory name: {reason}")]
    BadComponent {
        /// The component.
        part: String,
        /// What is wrong.
        reason: String,
    },
}

/// Lexical check of a relative path: not absolute, no `..`, no root or
/// prefix component, no NUL.
pub fn check_relative(rel: &str) -> Result<(), String> {
    if rel.is_empty() {
        return Err("it is empty".into());
    }
    if rel.contains('\0') {
        return Err("it contains a NUL byte".into());
    }
    let p = Path::new(rel);
    if p.is_absolute() || rel.starts_with('/') || rel.starts_with('\\') {
        return Err("it is absolute".into());
    }
    // Windows separators are not separators here, but a `..` between them
    // is refused too: the file may be read on another system.
    if rel.split(['/', '\\']).any(|c| c == "..") {
        return Err("it contains `..`".into());
    }
    for c in p.components() {
        match c {
            Component::Normal(_) | Component::CurDir => {}
            _ => return Err("it is not a plain relative path".into()),
        }
    }
    Ok(())
}

/// Resolves `rel` against `base`. Under the strict policy the path must be
/// relative without `..`, and, where it exists, its canonical form (all
/// symlinks followed) must lie inside the canonical `base`. A path that does
/// not exist passes the symlink check (reading it fails later with the OS
/// error naming it).
pub fn resolve_inside(base: &Path, rel: &str, policy: PathPolicy) -> Result<PathBuf, PathError> {
    let joined = base.join(rel);
    if policy.allow_outside {
        return Ok(joined);
    }
    let outside = |reason: String| PathError::Outside {
        path: rel.to_owned(),
        base: base.to_owned(),
        reason,
    };
    check_relative(rel).map_err(outside)?;
    if let (Ok(b), Ok(p)) = (base.canonicalize(), joined.canonicalize()) {
        if !p.starts_with(&b) {
            return Err(outside(format!(
                "it resolves to {} (through a symlink)",
                p.display()
            )));
        }
    }
    Ok(joined)
}

/// Checks one output path component: a plain name (no separator, not `.` or
/// `..`, no NUL, at most 255 bytes).
pub fn check_component(part: &str) -> Result<(), PathError> {
    let bad = |reason: &str| PathError::BadComponent {
        part: part.to_owned(),
        reason: reason.to_owned(),
    };
    if part.is_empty() {
        return Err(bad("empty"));
    }
    if part == "." || part == ".." {
        return Err(bad("a relative reference"));
    }
    if part.contains(['/', '\\']) {
        return Err(bad("contains a path separator"));
    }
    if part.contains('\0') {
        return Err(bad("contains a NUL byte"));
    }
    if part.len() > 255 {
        return Err(bad("longer than 255 bytes"));
    }
    Ok(())
}

/// `root/part/part/...`, every part checked by [`check_component`]: the
/// result is always inside `root`.
pub fn out_path(root: &Path, parts: &[&str]) -> Result<PathBuf, PathError> {
    let mut p = root.to_path_buf();
    for part in parts {
        check_component(part)?;
        p.push(part);
    }
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn ids() {
        for ok in ["A", "B", "worker-07", "p_1", &"x".repeat(64)] {
            assert!(check_id(ok).is_ok(), "{ok}");
        }
        for bad in [
            "",
            "../../escapeB",
            "A\" onmouseover=\"alert(1)",
            "a b",
            "a/b",
            ".",
            "é",
            &"x".repeat(65),
        ] {
            assert!(check_id(bad).is_err(), "{bad}");
        }
        assert!(check_id("a/b").expect_err("refused").contains(ID_RULE));
    }

    #[test]
    fn relative_paths() {
        for ok in ["A/trial_01", "./x.mcap", "a..b/c"] {
            assert!(check_relative(ok).is_ok(), "{ok}");
        }
        for bad in ["", "/etc/passwd", "../x", "A/../../x", "a\\..\\b", "x\0y"] {
            assert!(check_relative(bad).is_err(), "{bad}");
        }
    }

    #[cfg(unix)]
    #[test]
    fn symlink_out_of_the_base_is_refused() {
        let d = tempfile::tempdir().expect("tempdir");
        let base = d.path().join("ds");
        let outside = d.path().join("secret");
        std::fs::create_dir_all(&base).expect("mkdir");
        std::fs::create_dir_all(&outside).expect("mkdir");
        std::os::unix::fs::symlink(&outside, base.join("link")).expect("symlink");
        std::fs::create_dir_all(base.join("real")).expect("mkdir");
        let strict = PathPolicy::default();
        let e = resolve_inside(&base, "link", strict).expect_err("refused");
        assert!(e.to_string().contains("symlink"), "{e}");
        assert!(resolve_inside(&base, "real", strict).is_ok());
        assert!(resolve_inside(&base, "missing/file", strict).is_ok());
        let allow = PathPolicy {
            allow_outside: true,
        };
        assert_eq!(
            resolve_inside(&base, "link", allow).expect("allowed"),
            base.join("link")
        );
        assert!(resolve_inside(&base, "../secret", allow).is_ok());
        assert!(resolve_inside(&base, "../secret", strict).is_err());
    }

    #[test]
    fn out_paths() {
        let r = Path::new("/out");
        assert_eq!(
            out_path(r, &["models", "A", "m.json"]).expect("ok"),
            Path::new("/out/models/A/m.json")
        );
        for bad in ["..", ".", "", "a/b", "a\\b", "x\0"] {
            assert!(out_path(r, &["models", bad]).is_err(), "{bad:?}");
        }
    }

    /// The lexical form of a path built by `out_path` has no component that
    /// can leave the root.
    fn stays_inside(root: &Path, p: &Path) -> bool {
        p.strip_prefix(root)
            .is_ok_and(|rest| rest.components().all(|c| matches!(c, Component::Normal(_))))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4000))]

        #[test]
        fn any_string_is_a_valid_id_or_refused(s in any::<String>()) {
            match check_id(&s) {
                Ok(()) => {
                    prop_assert!(!s.is_empty() && s.len() <= ID_MAX);
                    prop_assert!(s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-'));
                    // A valid id is a safe single path component.
                    prop_assert!(check_component(&s).is_ok());
                    prop_assert!(stays_inside(Path::new("/r"), &out_path(Path::new("/r"), &[&s]).expect("ok")));
                }
                Err(m) => prop_assert!(m.contains(ID_RULE)),
            }
        }

        #[test]
        fn out_path_never_leaves_the_root(
            parts in proptest::collection::vec(
                prop_oneof![
                    any::<String>(),
                    Just("..".to_string()),
                    Just("../x".to_string()),
                    Just("/abs".to_string()),
                    "[a-z./\\\\]{0,6}",
                ],
                1..5,
            )
        ) {
            let root = Path::new("/r/out");
            let refs: Vec<&str> = parts.iter().map(String::as_str).collect();
            if let Ok(p) = out_path(root, &refs) {
                prop_assert!(stays_inside(root, &p), "{}", p.display());
            }
        }

        #[test]
        fn strict_resolution_stays_inside(rel in prop_oneof![
            any::<String>(),
            "(\\.\\./|[a-z]{1,3}/|/){0,4}[a-z]{0,3}",
        ]) {
            let base = Path::new("/nonexistent-base-dir");
            if let Ok(p) = resolve_inside(base, &rel, PathPolicy::default()) {
                let rest = p.strip_prefix(base).expect("under the base");
                prop_assert!(rest.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir)));
            }
        }
    }
}
