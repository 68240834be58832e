//! Sharded and resumable runs at the process boundary: shards of a run
//! merge into the single-machine run's report and partitions byte for byte,
//! a rerun does nothing, a killed run resumes to the same files, and the
//! bad cases (shard out of range, K = 0, shards of two runs, a missing
//! shard, two writers of one participant) are refused by name with nothing
//! overwritten.

use crate::common::{code, root, run, run_files as files, stderr, BIN};
use coworker::pipeline::shard::Lock;
use std::path::{Path, PathBuf};
use std::process::Command;

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn stdout(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A generated dataset of `participants` participants, 4 trials each.
fn dataset(dir: &Path, participants: u32) -> PathBuf {
    let data = dir.join("data");
    let o = run(&[
        "synth",
        "--cell",
        "datasets/paper-cell/cell.toml",
        "--out",
        s(&data),
        "--seed",
        "5",
        "--participants",
        &participants.to_string(),
        "--regular",
        "3",
        "--irregular",
        "1",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    data
}

/// `coworker run DATA --out OUT --sweep 0 EXTRA...`.
fn run_into(data: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["run", s(data), "--out", s(out), "--sweep", "0"];
    args.extend_from_slice(extra);
    run(&args)
}

/// The files not under `prefix`.
fn without(all: &[(PathBuf, Vec<u8>)], prefix: &str) -> Vec<(PathBuf, Vec<u8>)> {
    all.iter()
        .filter(|(p, _)| !p.starts_with(prefix))
        .cloned()
        .collect()
}

/// The files of `dir` under `prefix` (a table or the report's tables).
fn under<'a>(all: &'a [(PathBuf, Vec<u8>)], prefix: &str) -> Vec<&'a (PathBuf, Vec<u8>)> {
    all.iter().filter(|(p, _)| p.starts_with(prefix)).collect()
}

/// The files under each of `prefixes` are the same in `a` and `b`, names
/// and bytes (and there are some).
fn assert_same(a: &[(PathBuf, Vec<u8>)], b: &[(PathBuf, Vec<u8>)], prefixes: &[&str], what: &str) {
    for prefix in prefixes {
        let (x, y) = (under(a, prefix), under(b, prefix));
        assert!(!x.is_empty(), "{prefix}: no files");
        assert_eq!(
            x.iter().map(|f| &f.0).collect::<Vec<_>>(),
            y.iter().map(|f| &f.0).collect::<Vec<_>>(),
            "{prefix}: other files"
        );
        for (f, g) in x.iter().zip(&y) {
            assert!(f.1 == g.1, "{} differs {what}", f.0.display());
        }
    }
}

#[test]
fn shards_merge_into_the_single_run_and_reruns_do_nothing() {
    let d = tempfile::tempdir().expect("tmp");
    let data = dataset(d.path(), 3);
    let single = d.path().join("single");
    let o = run_into(&data, &single, &[]);
    let first_code = code(&o);
    assert!(matches!(first_code, 0 | 3), "{}", stderr(&o));
    assert!(stdout(&o).starts_with("Overall: "), "{}", stdout(&o));
    // A rerun of the finished run does nothing and says so, with the same
    // exit code; nothing is rewritten.
    let before = files(&single);
    let index = single.join("report/index.html");
    let mtime = std::fs::metadata(&index)
        .expect("index")
        .modified()
        .expect("mtime");
    let o = run_into(&data, &single, &[]);
    assert_eq!(code(&o), first_code, "{}", stderr(&o));
    assert!(stdout(&o).contains("nothing to do"), "{}", stdout(&o));
    assert_eq!(
        std::fs::metadata(&index)
            .expect("index")
            .modified()
            .expect("mtime"),
        mtime
    );
    // (The shard document counts what this run computed and skipped.)
    assert!(
        without(&files(&single), "shards") == without(&before, "shards"),
        "a rerun changed files"
    );

    // Two shards, one after the other; the report before the second names
    // what is missing and how to rerun it.
    let sharded = d.path().join("sharded");
    let o = run_into(&data, &sharded, &["--shard", "1/2"]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    assert!(stdout(&o).contains("shard 1/2 written"), "{}", stdout(&o));
    let o = run(&["report", s(&sharded)]);
    assert_eq!(code(&o), 1);
    let e = stderr(&o);
    assert!(
        e.contains("is not done")
            && e.contains("coworker run")
            && e.contains(&format!(
                "--shard 0/2 --out {} --seed 1 --learner paper --sweep 0",
                sharded.display()
            )),
        "{e}"
    );
    let shard1 = code(&o);
    let o = run_into(&data, &sharded, &["--shard", "0/2"]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    let shard0 = code(&o);
    let o = run(&["report", s(&sharded)]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    // The run warns where a shard or the report does (the drivers' rule).
    assert_eq!(shard0.max(shard1).max(code(&o)), first_code);
    let (a, b) = (files(&single), files(&sharded));
    assert_same(
        &a,
        &b,
        &[
            "report/tables",
            "deliveries",
            "prediction",
            "learning",
            "models",
            "run.json",
        ],
        "between the single and the sharded run",
    );
    // Every participant of every partitioned table, two-digit trials.
    for t in ["deliveries", "learning"] {
        for p in ["A", "B", "C"] {
            let dir = sharded.join(t).join(format!("participant={p}"));
            let trials: Vec<String> = std::fs::read_dir(&dir)
                .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
                .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
                .collect();
            assert!(!trials.is_empty(), "{}", dir.display());
            assert!(
                trials
                    .iter()
                    .all(|t| t.starts_with("trial=") && t.len() == 8),
                "{trials:?}"
            );
        }
    }

    // Bad shards: refused by the flag's parser, exit 2, named.
    for (bad, says) in [
        ("2/2", "out of range for 2 shards"),
        ("0/0", "K = 0"),
        ("1", "expected I/K"),
    ] {
        let o = run_into(&data, &sharded, &["--shard", bad]);
        assert_eq!(code(&o), 2, "{bad}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{bad}: {}", stderr(&o));
    }
    // A shard of another run (another seed) into the directory: refused,
    // nothing overwritten.
    let before = files(&sharded);
    let o = run_into(&data, &sharded, &["--shard", "0/2", "--seed", "2"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(stderr(&o).contains("holds another run"), "{}", stderr(&o));
    assert!(files(&sharded) == before, "a refused shard changed files");
    // Shard documents of two runs in one directory: the report refuses.
    let doc = sharded.join("shards/shard-1-of-2.json");
    let text = std::fs::read_to_string(&doc).expect("doc");
    let id = text
        .split("\"run_id\": \"")
        .nth(1)
        .and_then(|t| t.split('"').next())
        .expect("run_id")
        .to_string();
    std::fs::write(&doc, text.replace(&id, &"0".repeat(64))).expect("write");
    let o = run(&["report", s(&sharded)]);
    assert_eq!(code(&o), 1);
    assert!(
        stderr(&o).contains("shards of two different runs"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_killed_run_resumes_to_the_same_files() {
    let d = tempfile::tempdir().expect("tmp");
    let data = dataset(d.path(), 2);
    let whole = d.path().join("whole");
    let o = run_into(&data, &whole, &[]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    // SIGKILL once the first simulation is marked done.
    let killed = d.path().join("killed");
    let mut child = Command::new(BIN)
        .args(["run", s(&data), "--out", s(&killed), "--sweep", "0"])
        .env("RAYON_NUM_THREADS", "1")
        .current_dir(root())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn");
    let marked = |dir: &Path| -> bool {
        ["A", "B"].iter().any(|p| {
            std::fs::read_dir(dir.join("stages").join(p).join("sim/learning"))
                .map(|mut e| e.next().is_some())
                .unwrap_or(false)
        })
    };
    loop {
        if let Some(st) = child.try_wait().expect("wait") {
            panic!("the run finished ({st}) before a simulation was marked done");
        }
        if marked(&killed) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().expect("SIGKILL");
    let st = child.wait().expect("wait");
    assert!(st.code().is_none(), "killed by a signal: {st}");
    assert!(!killed.join("report").exists(), "killed before the report");
    let o = run_into(&data, &killed, &[]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("stages up to date"), "{out}");
    // The same files (no temporaries of the interrupted writes left), the
    // same bytes (the report's pages name their directory; the shard
    // document counts what each process did).
    let (a, b) = (
        without(&files(&whole), "shards"),
        without(&files(&killed), "shards"),
    );
    assert_eq!(
        a.iter().map(|f| &f.0).collect::<Vec<_>>(),
        b.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    assert_same(
        &a,
        &b,
        &[
            "report/tables",
            "deliveries",
            "prediction",
            "learning",
            "models",
            "stages",
            "run.json",
        ],
        "after the resume",
    );
    // --force recomputes every stage.
    let o = run_into(&data, &killed, &["--force"]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    assert!(!stdout(&o).contains("up to date"), "{}", stdout(&o));
}

#[test]
fn two_writers_of_one_participant_are_refused() {
    let d = tempfile::tempdir().expect("tmp");
    let data = dataset(d.path(), 2);
    let out = d.path().join("run");
    let o = run_into(&data, &out, &["--shard", "0/2"]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    // Shard 0/2 "still running": this test holds its lock.
    let lock = Lock::try_take(&out.join("shards/shard-0-of-2.lock"))
        .expect("lock file")
        .expect("free");
    let before = files(&out);
    for (extra, says) in [
        (
            vec!["--shard", "0/2"],
            "is being written by another process",
        ),
        (
            vec!["--shard", "0/3"],
            "is being written by shard 0/2 right now",
        ),
        (vec![], "is being written by shard 0/2 right now"),
    ] {
        let o = run_into(&data, &out, &extra);
        assert_eq!(code(&o), 1, "{extra:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{extra:?}: {}", stderr(&o));
    }
    assert!(files(&out) == before, "a refused writer changed files");
    drop(lock);
    // Not concurrent any more: shard 0/3 has shard 0/2's participant, whose
    // stages are up to date (keys do not depend on K).
    let o = run_into(&data, &out, &["--shard", "0/3"]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    assert!(stdout(&o).contains("0 stages computed"), "{}", stdout(&o));
    // The split into 3 supersedes the split into 2: the report merges one
    // split, and names the shard of the new split that has not run.
    assert!(!out.join("shards/shard-0-of-2.json").exists());
    let o = run(&["report", s(&out)]);
    assert_eq!(code(&o), 1);
    assert!(
        stderr(&o).contains("participant B is not done (its shard 1/3 has not started)"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn audit_shards_merge_into_the_unsharded_audit() {
    let d = tempfile::tempdir().expect("tmp");
    // Two owners: participant A of the dataset, and a bare recording.
    let inputs = [
        "datasets/recorded-cell",
        "datasets/recorded-cell/A/trial_10.record",
    ];
    let audit = |out: &Path, extra: &[&str]| {
        let mut args = vec!["audit"];
        args.extend_from_slice(&inputs);
        args.extend(["--out", s(out)]);
        args.extend_from_slice(extra);
        run(&args)
    };
    let whole = d.path().join("whole");
    let o = audit(&whole, &[]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    let sharded = d.path().join("sharded");
    let o = audit(&sharded, &["--shard", "1/2"]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("audit shard 1/2 written"),
        "{}",
        stdout(&o)
    );
    // The report before shard 0 names it and the command that reruns it.
    let o = run(&["report", s(&sharded)]);
    assert_eq!(code(&o), 1);
    assert!(
        stderr(&o).contains("is not audited") && stderr(&o).contains("--shard 0/2"),
        "{}",
        stderr(&o)
    );
    let o = audit(&sharded, &["--shard", "0/2"]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    // A rerun of a finished shard does nothing and says so.
    let o = audit(&sharded, &["--shard", "0/2"]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    assert!(stdout(&o).contains("up to date"), "{}", stdout(&o));
    let o = run(&["report", s(&sharded)]);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    let (a, b) = (files(&whole), files(&sharded));
    assert_same(
        &a,
        &b,
        &["audit-summary.json", "series", "findings", "deliveries"],
        "between the whole and the sharded audit",
    );
    // Bad shard: refused by the flag.
    let o = audit(&sharded, &["--shard", "2/2"]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("out of range"), "{}", stderr(&o));
}
