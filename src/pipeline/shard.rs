//! Sharded and resumable runs.
//!
//! `coworker run DATASET --shard I/K --out DIR` runs shard `I` (from 0) of
//! `K`: the participants [`partition`] assigns to it (whole participants, so
//! each participant's trial-by-trial learning stays in one process; balanced
//! by recording count). Shards of one run write into one run directory,
//! each only its participants' files, each file atomically; every shard
//! leaves `shards/shard-I-of-K.json` ([`ShardDoc`]), and `coworker report
//! DIR` merges the shard documents into `run.json` ([`merge`]) once every
//! participant is done. An unsharded run is shard 0/1.
//!
//! Every unit of work (a participant's learning, prediction, each
//! simulation group, the partitioned tables, the report) ends by writing a
//! stage mark ([`StageMark`], `stages/<participant>/<unit>.json`) holding its
//! key: the SHA-256 of the run's identity (manifest, cell, seed, sweep,
//! worker flags), the participant's recordings (their SHA-256), the unit's
//! name and the code (coworker's version and the SHA-256 of its executable,
//! so a rebuilt binary recomputes). A rerun skips a unit whose mark holds
//! the same key; a unit killed part-way has no mark and runs again.
//!
//! Locks are advisory file locks (`flock`), which the kernel releases when
//! the process dies, so a killed shard's retry is never refused by its own
//! stale lock: `.coworker.lock` (the directory: held briefly to check the
//! run's identity and claim participants, or for the whole of an unsharded
//! run) and `shards/shard-I-of-K.lock` (held by the shard's process).

use super::files::{read_json, write_json, Header, RunDoc};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Format of a shard document.
pub const SHARD_FORMAT: &str = "coworker.shard";
/// Its schema version.
pub const SHARD_SCHEMA: u32 = 1;
/// Format of a stage mark.
pub const STAGE_FORMAT: &str = "coworker.stage";
/// Its schema version.
pub const STAGE_SCHEMA: u32 = 1;

/// Shard `index` of `count` (`I/K` on the command line, `I` from 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShardSpec {
    /// From 0.
    pub index: u32,
    /// At least 1.
    pub count: u32,
}

impl ShardSpec {
    /// The whole run as one shard.
    pub const WHOLE: ShardSpec = ShardSpec { index: 0, count: 1 };

    /// Checked: `count >= 1`, `index < count`.
    pub fn new(index: u32, count: u32) -> Result<Self> {
        if count == 0 {
            bail!("shard count K = 0: a run has at least one shard (I/K with 0 <= I < K)");
        }
        if index >= count {
            bail!(
                "shard index {index} is out of range for {count} shard{} (0..={})",
                if count == 1 { "" } else { "s" },
                count - 1
            );
        }
        Ok(Self { index, count })
    }

    /// `shard-I-of-K`, the stem of its files under `shards/`.
    pub fn stem(&self) -> String {
        format!("shard-{}-of-{}", self.index, self.count)
    }
}

impl std::fmt::Display for ShardSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for ShardSpec {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        let (i, k) = s
            .split_once('/')
            .with_context(|| format!("expected I/K, e.g. 0/5, not {s:?}"))?;
        let num = |v: &str, what: &str| -> Result<u32> {
            v.trim()
                .parse::<u32>()
                .map_err(|_| anyhow::anyhow!("{what} {v:?} is not a whole number >= 0"))
        };
        // Flat messages: clap prints an error's outermost line only.
        Self::new(num(i, "index")?, num(k, "count")?)
    }
}

/// Assigns whole participants to `k` shards, balanced by their recording
/// counts: largest first (ties by name) onto the least-loaded shard (ties
/// to the lowest index), the longest-processing-time rule, whose largest
/// load is within 4/3 of the best possible. Deterministic: the same
/// manifest gives the same partition on every machine. Each shard's list
/// keeps the input order.
pub fn partition(counts: &[(String, usize)], k: u32) -> Vec<Vec<String>> {
    let k = k.max(1) as usize;
    let mut order: Vec<usize> = (0..counts.len()).collect();
    order.sort_by(|&a, &b| {
        counts[b]
            .1
            .cmp(&counts[a].1)
            .then_with(|| counts[a].0.cmp(&counts[b].0))
    });
    let mut load = vec![0usize; k];
    let mut owner = vec![0usize; counts.len()];
    for i in order {
        let s = (0..k).min_by_key(|&s| (load[s], s)).unwrap_or(0);
        load[s] += counts[i].1;
        owner[i] = s;
    }
    let mut shards = vec![Vec::new(); k];
    for (i, (p, _)) in counts.iter().enumerate() {
        shards[owner[i]].push(p.clone());
    }
    shards
}

/// SHA-256 (hex) of length-prefixed parts, so `["ab", "c"]` and
/// `["a", "bc"]` differ.
pub fn key_of(parts: &[&str]) -> String {
    let mut h = Sha256::new();
    for p in parts {
        h.update((p.len() as u64).to_le_bytes());
        h.update(p.as_bytes());
    }
    hex(&h.finalize())
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// coworker's version and the SHA-256 of the running executable: what
/// computed a stage.
pub fn code_id() -> &'static str {
    static ID: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    ID.get_or_init(|| {
        // Streamed: the executable is tens of MB.
        let exe = std::env::current_exe()
            .ok()
            .and_then(|p| std::fs::File::open(p).ok())
            .and_then(|mut f| {
                let mut h = Sha256::new();
                std::io::copy(&mut f, &mut h).ok()?;
                Some(hex(&h.finalize()))
            })
            .unwrap_or_else(|| "unknown-executable".into());
        format!("{} {exe}", crate::WRITTEN_BY)
    })
}

/// A shard's state: `running` from its start, `done` with its part of the
/// run document at its end.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShardDoc {
    /// Format, schema, writer.
    #[serde(flatten)]
    pub header: Header,
    /// The run's identity ([`key_of`] the manifest, cell, seed, sweep, worker flags).
    pub run_id: String,
    /// The dataset directory as given.
    pub dataset: String,
    /// `I/K`.
    pub shard: String,
    /// I.
    pub index: u32,
    /// K.
    pub count: u32,
    /// The `run` options besides the dataset, the shard and `--out` (for
    /// the command that reruns a missing shard).
    #[serde(default)]
    pub options: String,
    /// This shard's participants.
    pub participants: Vec<String>,
    /// Every participant of the run, in manifest order.
    pub all_participants: Vec<String>,
    /// Every shard's participants ([`partition`]), for naming a missing one.
    pub partition: Vec<Vec<String>>,
    /// `running` or `done`.
    pub status: String,
    /// `ok` or `warnings` once done.
    pub outcome: Option<String>,
    /// Stages computed and skipped (their mark unchanged) once done.
    pub computed: usize,
    /// Stages skipped.
    pub skipped: usize,
    /// The run document with this shard's models, once done.
    pub run: Option<RunDoc>,
}

/// The mark a finished unit of work leaves.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageMark {
    /// Format, schema, writer.
    #[serde(flatten)]
    pub header: Header,
    /// e.g. `A/learn`, `A/sim/test`, `report`.
    pub unit: String,
    /// Its key.
    pub key: String,
    /// `ok` or `warnings`.
    pub outcome: String,
}

/// The stage marks of a run directory.
#[derive(Debug, Clone)]
pub struct Stages {
    dir: PathBuf,
    force: bool,
}

impl Stages {
    /// Marks under `run_dir/stages`; with `force` no mark counts.
    pub fn new(run_dir: &Path, force: bool) -> Self {
        Self {
            dir: run_dir.join("stages"),
            force,
        }
    }

    fn path(&self, unit: &str) -> Result<PathBuf> {
        let parts: Vec<&str> = unit.split('/').collect();
        let mut p = crate::io::untrusted::out_path(&self.dir, &parts)?;
        p.set_extension("json");
        Ok(p)
    }

    /// The outcome of `unit` if its mark holds `key` (and not forced).
    pub fn done(&self, unit: &str, key: &str) -> Result<Option<super::Outcome>> {
        if self.force {
            return Ok(None);
        }
        let p = self.path(unit)?;
        if !p.is_file() {
            return Ok(None);
        }
        // An unreadable mark (another version, damaged) means: recompute.
        let Ok(m) = read_json::<StageMark>(&p, STAGE_FORMAT, STAGE_SCHEMA) else {
            return Ok(None);
        };
        Ok((m.key == key).then(|| outcome_of(&m.outcome)))
    }

    /// Removes `unit`'s mark before it is recomputed, so a kill part-way
    /// leaves it unmarked.
    pub fn start(&self, unit: &str) -> Result<()> {
        let p = self.path(unit)?;
        match std::fs::remove_file(&p) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                Err(e).with_context(|| format!("removing {}", p.display()))
            }
            _ => Ok(()),
        }
    }

    /// Marks `unit` done with `key`.
    pub fn finish(&self, unit: &str, key: &str, outcome: super::Outcome) -> Result<()> {
        write_json(
            &self.path(unit)?,
            &StageMark {
                header: Header::new(STAGE_FORMAT, STAGE_SCHEMA),
                unit: unit.into(),
                key: key.into(),
                outcome: outcome_name(outcome).into(),
            },
        )
    }
}

/// `ok` or `warnings`.
pub fn outcome_name(o: super::Outcome) -> &'static str {
    if o == super::Outcome::Warnings {
        "warnings"
    } else {
        "ok"
    }
}

fn outcome_of(s: &str) -> super::Outcome {
    if s == "warnings" {
        super::Outcome::Warnings
    } else {
        super::Outcome::Ok
    }
}

/// An advisory exclusive lock on a file, released on drop or when the
/// process ends.
#[derive(Debug)]
pub struct Lock {
    file: File,
    path: PathBuf,
}

impl Lock {
    fn open(path: &Path) -> Result<File> {
        if let Some(p) = path.parent() {
            std::fs::create_dir_all(p).with_context(|| format!("creating {}", p.display()))?;
        }
        std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(path)
            .with_context(|| format!("opening the lock file {}", path.display()))
    }

    /// The lock, or None when another process holds it.
    pub fn try_take(path: &Path) -> Result<Option<Lock>> {
        let l = Self::try_lock(path)?;
        if let Some(l) = &l {
            l.note();
        }
        Ok(l)
    }

    fn try_lock(path: &Path) -> Result<Option<Lock>> {
        let file = Self::open(path)?;
        match file.try_lock() {
            Ok(()) => Ok(Some(Lock {
                file,
                path: path.to_owned(),
            })),
            Err(std::fs::TryLockError::WouldBlock) => Ok(None),
            Err(std::fs::TryLockError::Error(e)) => {
                Err(e).with_context(|| format!("locking {}", path.display()))
            }
        }
    }

    /// Waits up to `wait` for the lock; then an error naming who holds it.
    pub fn take(path: &Path, wait: std::time::Duration) -> Result<Lock> {
        let t0 = std::time::Instant::now();
        loop {
            if let Some(l) = Self::try_take(path)? {
                return Ok(l);
            }
            if t0.elapsed() >= wait {
                bail!(
                    "{} is held by another coworker process ({}) for more than {} s; wait for it to finish",
                    path.display(),
                    holder(path),
                    wait.as_secs()
                );
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    }

    /// Whether another process holds the lock at `path` (a missing file: no).
    pub fn held(path: &Path) -> Result<bool> {
        if !path.is_file() {
            return Ok(false);
        }
        // Probed without writing this process into the file.
        Ok(Self::try_lock(path)?.is_none())
    }

    /// Writes who holds it into the file (for the error another process prints).
    fn note(&self) {
        use std::io::{Seek, Write};
        let mut f = &self.file;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .or_else(|_| std::env::var("HOSTNAME"))
            .unwrap_or_default();
        let _ = f.set_len(0);
        let _ = f.seek(std::io::SeekFrom::Start(0));
        let _ = writeln!(f, "pid {} host {host}", std::process::id());
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Who the lock file says holds it.
fn holder(path: &Path) -> String {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "holder unknown".into())
}

/// The versioned documents `shards/<prefix>*.json` under `dir`, by file
/// name, read as `format` (schema <= `max_schema`).
pub fn docs_in<T: serde::de::DeserializeOwned>(
    dir: &Path,
    prefix: &str,
    format: &str,
    max_schema: u32,
) -> Result<Vec<(PathBuf, T)>> {
    let d = dir.join("shards");
    if !d.is_dir() {
        return Ok(Vec::new());
    }
    let mut names: Vec<PathBuf> = std::fs::read_dir(&d)
        .with_context(|| format!("reading {}", d.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|x| x == "json")
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with(prefix))
        })
        .collect();
    names.sort();
    names
        .into_iter()
        .map(|p| {
            let doc = read_json(&p, format, max_schema)?;
            Ok((p, doc))
        })
        .collect()
}

/// The shard documents of a run directory, by file name.
pub fn shard_docs(run_dir: &Path) -> Result<Vec<(PathBuf, ShardDoc)>> {
    docs_in(run_dir, "shard-", SHARD_FORMAT, SHARD_SCHEMA)
}

/// SHA-256 (hex) of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// The run document of a directory of shards: every shard document must
/// belong to one run, and every participant of it must be in a shard that
/// is done. A missing participant is named with its shard and the command
/// that reruns it.
pub fn merge(run_dir: &Path) -> Result<RunDoc> {
    let docs = shard_docs(run_dir)?;
    let Some((first_path, first)) = docs.first() else {
        bail!(
            "{}: no run.json and no shards/shard-*.json: not a run directory written by `coworker run`",
            run_dir.display()
        );
    };
    for (p, d) in &docs {
        if d.run_id != first.run_id {
            bail!(
                "{}: shards of two different runs: {} is run {} (dataset {}), {} is run {} (dataset {}); \
                 put each run in its own directory",
                run_dir.display(),
                first_path.display(),
                short(&first.run_id),
                first.dataset,
                p.display(),
                short(&d.run_id),
                d.dataset
            );
        }
    }
    let mut models = Vec::new();
    let mut base: Option<RunDoc> = None;
    // The snapshot a done shard names must be the file there now (not one
    // a later run of the participant replaced).
    let current = |m: &super::files::ModelRef| -> bool {
        crate::io::manifest::InputRef::of(&run_dir.join(&m.snapshot.path))
            .is_ok_and(|r| r.sha256 == m.snapshot.sha256)
    };
    for want in &first.all_participants {
        let found = docs.iter().find_map(|(_, d)| {
            let run = d.run.as_ref().filter(|_| d.status == "done")?;
            run.models
                .iter()
                .find(|m| &m.participant == want && current(m))
                .map(|m| (m.clone(), run))
        });
        match found {
            Some((m, run)) => {
                models.push(m);
                base.get_or_insert_with(|| run.clone());
            }
            None => {
                let (spec, state) = docs
                    .iter()
                    .find(|(_, d)| d.participants.contains(want))
                    .map(|(_, d)| {
                        let lock = run_dir
                            .join("shards")
                            .join(format!("shard-{}-of-{}.lock", d.index, d.count));
                        let state = match d.status.as_str() {
                            "running" if !Lock::held(&lock).unwrap_or(true) => {
                                "interrupted (its process is gone)".to_string()
                            }
                            "done" => "done, but its snapshot has changed since".to_string(),
                            s => s.to_string(),
                        };
                        (d.shard.clone(), format!("its shard {} is {state}", d.shard))
                    })
                    .unwrap_or_else(|| {
                        let i = first
                            .partition
                            .iter()
                            .position(|s| s.contains(want))
                            .unwrap_or(0);
                        let spec = format!("{i}/{}", first.count);
                        (spec.clone(), format!("its shard {spec} has not started"))
                    });
                bail!(
                    "{}: participant {want} is not done ({state}); rerun that shard: \
                     coworker run {} --shard {spec} --out {}{}{}",
                    run_dir.display(),
                    first.dataset,
                    run_dir.display(),
                    if first.options.is_empty() { "" } else { " " },
                    first.options
                );
            }
        }
    }
    let mut doc = base.context("no shard is done")?;
    doc.models = models;
    doc.participants = first.all_participants.clone();
    Ok(doc)
}

/// The first 12 hex digits of a key.
pub fn short(key: &str) -> &str {
    &key[..key.len().min(12)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn specs_parse_and_refuse() {
        assert_eq!(
            "2/5".parse::<ShardSpec>().expect("valid"),
            ShardSpec::new(2, 5).expect("valid")
        );
        assert_eq!(ShardSpec::new(2, 5).expect("valid").to_string(), "2/5");
        assert_eq!(ShardSpec::new(2, 5).expect("valid").stem(), "shard-2-of-5");
        let e = format!("{:#}", "5/5".parse::<ShardSpec>().expect_err("refused"));
        assert!(e.contains("out of range for 5 shards (0..=4)"), "{e}");
        let e = format!("{:#}", "0/0".parse::<ShardSpec>().expect_err("refused"));
        assert!(e.contains("K = 0"), "{e}");
        for bad in ["3", "a/2", "1/-2", "-1/3", ""] {
            assert!(bad.parse::<ShardSpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn partition_by_hand() {
        let c = |v: &[(&str, usize)]| -> Vec<(String, usize)> {
            v.iter().map(|(p, n)| (p.to_string(), *n)).collect()
        };
        // 14, 14, 10, 6, 4 onto 2: A(14)->0, B(14)->1, C(10)->0 (24),
        // D(6)->1 (20), E(4)->1 (24).
        let p = partition(
            &c(&[("A", 14), ("B", 14), ("C", 10), ("D", 6), ("E", 4)]),
            2,
        );
        assert_eq!(p, vec![vec!["A", "C"], vec!["B", "D", "E"]]);
        // More shards than participants: the rest are empty.
        let p = partition(&c(&[("A", 3), ("B", 3)]), 4);
        assert_eq!(p[0], vec!["A"]);
        assert_eq!(p[1], vec!["B"]);
        assert!(p[2].is_empty() && p[3].is_empty());
    }

    #[test]
    fn keys_are_length_prefixed() {
        assert_ne!(key_of(&["ab", "c"]), key_of(&["a", "bc"]));
        assert_eq!(key_of(&["x"]), key_of(&["x"]));
        assert_eq!(key_of(&[]).len(), 64);
    }

    proptest! {
        #[test]
        fn partition_covers_once_and_balances(
            n in prop::collection::vec(1usize..30, 0..40),
            k in 1u32..8,
        ) {
            let counts: Vec<(String, usize)> =
                n.iter().enumerate().map(|(i, c)| (format!("P{i:02}"), *c)).collect();
            let shards = partition(&counts, k);
            prop_assert_eq!(shards.len(), k as usize);
            let mut all: Vec<String> = shards.concat();
            all.sort();
            let mut want: Vec<String> = counts.iter().map(|c| c.0.clone()).collect();
            want.sort();
            prop_assert_eq!(all, want);
            // LPT: the largest load is at most the mean plus the largest item.
            let load = |s: &Vec<String>| -> usize {
                s.iter().map(|p| counts.iter().find(|c| &c.0 == p).expect("valid").1).sum()
            };
            let total: usize = n.iter().sum();
            let biggest = n.iter().copied().max().unwrap_or(0);
            for s in &shards {
                prop_assert!(load(s) as f64 <= total as f64 / k as f64 + biggest as f64);
            }
            prop_assert_eq!(partition(&counts, k), shards);
        }
    }
}
