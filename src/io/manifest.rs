//! The dataset manifest (`manifest.toml`): one entry per trial recording with
//! participant, trial index, label (regular / irregular), role (learn / test),
//! path, and - for generated data - the ground-truth task segments.
//!
//! Readers probe `{format, schema_version}` first: another kind of file, or a
//! newer schema, is a clear error.

use super::untrusted::{check_id, check_relative, resolve_inside, PathPolicy};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// The manifest's `format` value.
pub const FORMAT: &str = "coworker.manifest";
/// The schema version this build writes and reads.
pub const SCHEMA_VERSION: u32 = 1;

/// Why a manifest could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ManifestError {
    /// Could not read or write.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not TOML, or fields of the wrong shape.
    #[error("{}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// Parser message.
        message: String,
    },
    /// A file of another kind.
    #[error("{}: format is {found:?}, expected {FORMAT:?}", path.display())]
    WrongFormat {
        /// The file.
        path: PathBuf,
        /// The format found.
        found: String,
    },
    /// Written by a newer coworker.
    #[error("{}: schema_version {found} is newer than this coworker reads ({SCHEMA_VERSION}); upgrade coworker", path.display())]
    TooNew {
        /// The file.
        path: PathBuf,
        /// The version found.
        found: u32,
    },
    /// Older than any schema this build reads (v1 is the first; missing counts as 0).
    #[error("{}: schema_version {found} (or none) predates schema 1, the oldest this coworker reads; add `schema_version = 1` if the file otherwise follows schema 1", path.display())]
    TooOld {
        /// The file.
        path: PathBuf,
        /// The version found.
        found: u32,
    },
    /// A trial entry is inconsistent.
    #[error("{}: trial {index}: {reason}", path.display())]
    BadEntry {
        /// The file.
        path: PathBuf,
        /// Entry position (0-based).
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// A selection matched nothing.
    #[error("{}: no trial matches {what}", path.display())]
    NoMatch {
        /// The file.
        path: PathBuf,
        /// The selection.
        what: String,
    },
}

/// Regular or irregular motion (Sec. VI).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Label {
    /// The worker's usual way of moving.
    Regular,
    /// A different way of moving that still arrives.
    Irregular,
}

/// What a trial is for in the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Learning trial (models are updated after it).
    Learn,
    /// Held-back test trial.
    Test,
}

/// A ground-truth interval the worker spends at a working position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskSegment {
    /// Working-position name.
    pub task: String,
    /// Arrival, s since the recording's first sample.
    pub start_s: f64,
    /// Departure, s since the recording's first sample.
    pub end_s: f64,
}

/// One trial recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    /// Participant id.
    pub participant: String,
    /// Trial index within the participant, from 1.
    pub index: u32,
    /// Regular or irregular.
    pub label: Label,
    /// Learn or test.
    pub role: Role,
    /// Recording path, relative to the manifest's directory.
    pub path: String,
    /// Irregular pattern name (generated data).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pattern: Option<String>,
    /// Ground-truth dwell intervals (generated data).
    #[serde(default, rename = "segment", skip_serializing_if = "Vec::is_empty")]
    pub segments: Vec<TaskSegment>,
}

/// A file an output was made from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputRef {
    /// Path as given.
    pub path: String,
    /// Size, bytes.
    pub bytes: u64,
    /// SHA-256, hex.
    pub sha256: String,
}

impl InputRef {
    /// Hashes a file, or every file of a directory (a rosbag2 bag) in name order.
    pub fn of(path: &Path) -> std::io::Result<Self> {
        let mut files = vec![path.to_owned()];
        if path.is_dir() {
            files = std::fs::read_dir(path)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file())
                .collect();
            files.sort();
        }
        let mut h = Sha256::new();
        let mut bytes = 0;
        // Streamed through a fixed buffer: recordings can be gigabytes.
        let mut buf = vec![0u8; 1 << 20];
        for f in files {
            let mut r = std::fs::File::open(&f)?;
            loop {
                let n = match std::io::Read::read(&mut r, &mut buf) {
                    Ok(0) => break,
                    Ok(n) => n,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                    Err(e) => return Err(e),
                };
                bytes += n as u64;
                h.update(&buf[..n]);
            }
        }
        Ok(Self {
            path: path.display().to_string(),
            bytes,
            sha256: hex(&h.finalize()),
        })
    }
}

/// Lower-case hex of bytes.
pub fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Where a file came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Provenance {
    /// The command that wrote it.
    pub command: String,
    /// Random seed, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Inputs with sizes and hashes.
    #[serde(default)]
    pub inputs: Vec<InputRef>,
    /// Parameters, as a TOML table.
    #[serde(default)]
    pub parameters: toml::Table,
}

/// A dataset manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// Schema version.
    pub schema_version: u32,
    /// Writer, e.g. `coworker 0.1.0` (empty when hand-written).
    #[serde(default)]
    pub written_by: String,
    /// Dataset name.
    #[serde(default)]
    pub name: String,
    /// Cell file, relative to the manifest's directory.
    #[serde(default = "default_cell")]
    pub cell: String,
    /// Where it came from.
    #[serde(default)]
    pub provenance: Provenance,
    /// The trials.
    #[serde(default, rename = "trial")]
    pub trials: Vec<Trial>,
}

/// `line N: ` for the `i`-th `[[trial]]` table header in `text` (1-based),
/// empty when the manifest does not use table headers.
fn line_prefix(text: &str, i: usize) -> String {
    text.lines()
        .enumerate()
        .filter(|(_, l)| l.trim_start().starts_with("[[trial]]"))
        .nth(i)
        .map_or(String::new(), |(n, _)| format!("line {}: ", n + 1))
}

fn default_cell() -> String {
    "cell.toml".into()
}

#[derive(Deserialize)]
struct Probe {
    format: Option<String>,
    schema_version: Option<u32>,
}

/// A participant + trial-range selection, e.g. `B` and `1-9`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Selection {
    /// Participant id; all when `None`.
    pub participant: Option<String>,
    /// Trial indices; all when `None`.
    pub indices: Option<Vec<u32>>,
}

/// The most trial indices one selection may name (a typo such as
/// `1-4000000000` is an error, not a 16 GB list).
pub const MAX_SELECTED: u32 = 100_000;

/// Parses `1-9`, `3`, `1,4,7-9`.
pub fn parse_indices(s: &str) -> Result<Vec<u32>, String> {
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let bad = || format!("{part:?} is not a trial index or range like 1-9");
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (u32, u32) = (
                    a.trim().parse().map_err(|_| bad())?,
                    b.trim().parse().map_err(|_| bad())?,
                );
                if a > b {
                    return Err(bad());
                }
                if b - a >= MAX_SELECTED || out.len() as u32 + (b - a) >= MAX_SELECTED {
                    return Err(format!("{part:?} selects more than {MAX_SELECTED} trials"));
                }
                out.extend(a..=b);
            }
            None => out.push(part.parse().map_err(|_| bad())?),
        }
    }
    if out.is_empty() {
        return Err("empty trial selection".into());
    }
    Ok(out)
}

impl Manifest {
    /// A new manifest written by this build.
    pub fn new(name: &str, provenance: Provenance) -> Self {
        Self {
            format: FORMAT.into(),
            schema_version: SCHEMA_VERSION,
            written_by: crate::WRITTEN_BY.into(),
            name: name.into(),
            cell: default_cell(),
            provenance,
            trials: Vec::new(),
        }
    }

    /// Parses manifest text, probing format and version first; trial paths
    /// must stay inside the dataset.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ManifestError> {
        Self::parse_with(text, path, PathPolicy::default())
    }

    /// [`Manifest::parse`] under a path policy (`--allow-outside-paths`).
    /// Participant ids always follow [`super::untrusted::ID_RULE`]: they become directory
    /// names and partition keys.
    pub fn parse_with(text: &str, path: &Path, policy: PathPolicy) -> Result<Self, ManifestError> {
        let parse = |e: toml::de::Error| ManifestError::Parse {
            path: path.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        };
        let probe: Probe = toml::from_str(text).map_err(parse)?;
        let found = probe.format.unwrap_or_default();
        if found != FORMAT {
            return Err(ManifestError::WrongFormat {
                path: path.to_owned(),
                found,
            });
        }
        let v = probe.schema_version.unwrap_or(0);
        if v > SCHEMA_VERSION {
            return Err(ManifestError::TooNew {
                path: path.to_owned(),
                found: v,
            });
        }
        if v < 1 {
            return Err(ManifestError::TooOld {
                path: path.to_owned(),
                found: v,
            });
        }
        let m: Manifest = toml::from_str(text).map_err(parse)?;
        for (i, t) in m.trials.iter().enumerate() {
            let bad = |reason: String| ManifestError::BadEntry {
                path: path.to_owned(),
                index: i,
                reason,
            };
            if let Err(why) = check_id(&t.participant) {
                return Err(bad(format!("{}participant id {why}", line_prefix(text, i))));
            }
            if !policy.allow_outside {
                if let Err(why) = check_relative(&t.path) {
                    return Err(bad(format!(
                        "{}path {:?} must stay inside the dataset: {why} (pass --allow-outside-paths to read it anyway)",
                        line_prefix(text, i),
                        t.path
                    )));
                }
            }
            if m.trials[..i]
                .iter()
                .any(|o| o.participant == t.participant && o.index == t.index)
            {
                return Err(bad(format!(
                    "participant {} trial {} listed twice",
                    t.participant, t.index
                )));
            }
            for s in &t.segments {
                if !(s.start_s.is_finite() && s.end_s.is_finite() && s.start_s <= s.end_s) {
                    return Err(bad(format!("segment {:?} has bad times", s.task)));
                }
            }
        }
        Ok(m)
    }

    /// Reads `manifest.toml` from a dataset directory (or a manifest path);
    /// every trial path must resolve inside the dataset directory (symlinks
    /// followed).
    pub fn load(path: &Path) -> Result<(Self, PathBuf), ManifestError> {
        Self::load_with(path, PathPolicy::default())
    }

    /// [`Manifest::load`] under a path policy (`--allow-outside-paths`).
    pub fn load_with(path: &Path, policy: PathPolicy) -> Result<(Self, PathBuf), ManifestError> {
        let file = if path.is_dir() {
            path.join("manifest.toml")
        } else {
            path.to_owned()
        };
        let text = std::fs::read_to_string(&file).map_err(|source| ManifestError::Io {
            path: file.clone(),
            source,
        })?;
        static PARSED: crate::io::memo::Memo<Manifest> = crate::io::memo::Memo::new();
        let m = PARSED.get_or(&file, &text, u64::from(policy.allow_outside), || {
            Self::parse_with(&text, &file, policy)
        })?;
        let root = file.parent().map(PathBuf::from).unwrap_or_default();
        for (i, t) in m.trials.iter().enumerate() {
            resolve_inside(&root, &t.path, policy).map_err(|e| ManifestError::BadEntry {
                path: file.clone(),
                index: i,
                reason: format!("{}{e}", line_prefix(&text, i)),
            })?;
        }
        Ok((m, file))
    }

    /// TOML text of the manifest.
    pub fn to_toml(&self) -> String {
        // Serialising plain data to TOML cannot fail.
        toml::to_string(self).unwrap_or_default()
    }

    /// Trials matching a selection, in participant then index order.
    pub fn select(&self, sel: &Selection, path: &Path) -> Result<Vec<&Trial>, ManifestError> {
        let mut v: Vec<&Trial> = self
            .trials
            .iter()
            .filter(|t| sel.participant.as_ref().is_none_or(|p| &t.participant == p))
            .filter(|t| sel.indices.as_ref().is_none_or(|ix| ix.contains(&t.index)))
            .collect();
        v.sort_by(|a, b| (&a.participant, a.index).cmp(&(&b.participant, b.index)));
        if v.is_empty() {
            return Err(ManifestError::NoMatch {
                path: path.to_owned(),
                what: format!(
                    "participant {} trials {}",
                    sel.participant.as_deref().unwrap_or("*"),
                    sel.indices
                        .as_ref()
                        .map(|i| format!("{i:?}"))
                        .unwrap_or_else(|| "*".into())
                ),
            });
        }
        Ok(v)
    }

    /// Distinct participants in order of first appearance.
    pub fn participants(&self) -> Vec<String> {
        let mut v: Vec<String> = Vec::new();
        for t in &self.trials {
            if !v.contains(&t.participant) {
                v.push(t.participant.clone());
            }
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Manifest {
        let mut m = Manifest::new("t", Provenance::default());
        for (p, i, l) in [
            ("A", 1, Label::Regular),
            ("A", 2, Label::Irregular),
            ("B", 1, Label::Regular),
        ] {
            m.trials.push(Trial {
                participant: p.into(),
                index: i,
                label: l,
                role: Role::Learn,
                path: format!("{p}/trial_{i:02}"),
                pattern: None,
                segments: vec![TaskSegment {
                    task: "Task 1".into(),
                    start_s: 1.0,
                    end_s: 2.5,
                }],
            });
        }
        m
    }

    #[test]
    fn round_trip_and_select() {
        let m = sample();
        let p = Path::new("m.toml");
        let back = Manifest::parse(&m.to_toml(), p).expect("parses");
        assert_eq!(back, m);
        let sel = Selection {
            participant: Some("A".into()),
            indices: Some(parse_indices("2-5").expect("range")),
        };
        let v = back.select(&sel, p).expect("match");
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].label, Label::Irregular);
        assert!(back
            .select(
                &Selection {
                    participant: Some("Z".into()),
                    indices: None
                },
                p
            )
            .is_err());
    }

    #[test]
    fn probe_rejects_other_kinds_and_newer_versions() {
        let p = Path::new("m.toml");
        let e = Manifest::parse("format = \"coworker.model\"\nschema_version = 1\n", p)
            .expect_err("kind");
        assert!(e.to_string().contains("coworker.model"), "{e}");
        let e = Manifest::parse("format = \"coworker.manifest\"\nschema_version = 99\n", p)
            .expect_err("new");
        assert!(e.to_string().contains("newer"), "{e}");
        let e = Manifest::parse(
            "format = \"coworker.manifest\"\nschema_version = 1\n[[trial]]\nparticipant=\"A\"\nindex=1\nlabel=\"regular\"\nrole=\"learn\"\npath=\"../x\"\n",
            p,
        )
        .expect_err("escape");
        assert!(e.to_string().contains("inside the dataset"), "{e}");
    }

    #[test]
    fn index_ranges() {
        assert_eq!(parse_indices("1-3,7").expect("ok"), vec![1, 2, 3, 7]);
        assert!(parse_indices("3-1").is_err());
        assert!(parse_indices("x").is_err());
        assert!(parse_indices("1-4000000000").is_err_and(|e| e.contains("more than")));
        assert_eq!(parse_indices("1-100000").map(|v| v.len()), Ok(100_000));
    }
}
