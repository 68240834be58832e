//! The CLI at the process boundary: exit codes, messages naming the file,
//! determinism of generated data, and the README's commands.

use std::path::Path;
use std::process::Command;

use crate::common;

use crate::common::{code, root, run, stderr, BIN};

#[test]
fn usage_errors_exit_2_and_help_exits_0() {
    assert_eq!(code(&run(&["--help"])), 0);
    assert_eq!(code(&run(&["inspect", "--no-such-flag", "x"])), 2);
    assert_eq!(code(&run(&[])), 2);
    assert_eq!(code(&run(&["completions", "bash"])), 0);
}

#[test]
fn report_refuses_a_directory_that_is_not_a_run() {
    let o = run(&["report", "datasets/paper-cell"]);
    assert_eq!(code(&o), 1);
    assert!(
        stderr(&o).contains("run.json") && stderr(&o).contains("not a run directory"),
        "{}",
        stderr(&o)
    );
    assert!(o.stdout.is_empty(), "report printed output");
}

#[test]
fn inspect_dataset_json_has_the_documented_fields() {
    let o = run(&["inspect", "--json", "datasets/paper-cell"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let arr = v.as_array().expect("array");
    assert_eq!(arr.len(), 70, "5 participants x 14 trials");
    for r in arr {
        assert!(r["path"].is_string());
        assert!(r["duration_s"].as_f64().expect("duration") > 5.0);
        assert!(r["issues"].as_array().expect("issues").is_empty(), "{r}");
        let t = &r["topics"][0];
        assert_eq!(t["name"], "/worker/position");
        assert_eq!(t["type"], "geometry_msgs/msg/PointStamped");
        assert!(t["count"].as_u64().expect("count") > 100);
        let rate = t["rate_hz"].as_f64().expect("rate");
        assert!((rate - 1.0 / 0.03).abs() < 0.05, "{rate}");
    }
}

#[test]
fn truncated_recording_is_salvaged_with_exit_3() {
    let d = tempfile::tempdir().expect("tmp");
    let src = root().join("datasets/paper-cell/A/trial_01/trial_01_0.mcap");
    let bytes = std::fs::read(&src).expect("read");
    let cut = d.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let o = run(&["inspect", cut.to_str().expect("utf8")]);
    assert_eq!(code(&o), 3, "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("truncated") && out.contains("cut.mcap"),
        "{out}"
    );
}

#[test]
fn bad_inputs_exit_1_naming_the_file() {
    let d = tempfile::tempdir().expect("tmp");
    let junk = d.path().join("junk.mcap");
    std::fs::write(&junk, vec![0x42u8; 1000]).expect("write");
    let o = run(&["inspect", junk.to_str().expect("utf8")]);
    assert_eq!(code(&o), 1);
    assert!(
        stderr(&o).contains("junk.mcap") && stderr(&o).contains("not an MCAP"),
        "{}",
        stderr(&o)
    );
    let o = run(&["inspect", "does/not/exist.mcap"]);
    assert_eq!(code(&o), 1);
    assert!(stderr(&o).contains("does/not/exist.mcap"), "{}", stderr(&o));
    // A bad cell file names the file and the key.
    let cell = d.path().join("bad-cell.toml");
    std::fs::write(&cell, "[planner]\nw = -5.0\n").expect("write");
    let o = run(&[
        "synth",
        "--cell",
        cell.to_str().expect("utf8"),
        "--out",
        d.path().join("x").to_str().expect("utf8"),
    ]);
    assert_eq!(code(&o), 1);
    let e = stderr(&o);
    assert!(
        e.contains("bad-cell.toml") && e.contains("planner.w"),
        "{e}"
    );
    assert!(
        !d.path().join("x/manifest.toml").exists(),
        "nothing written on a bad cell"
    );
}

fn tree_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("ls") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).expect("prefix").display().to_string();
                out.push((rel, std::fs::read(&p).expect("read")));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn synth_is_deterministic_and_refuses_to_overwrite() {
    let d = tempfile::tempdir().expect("tmp");
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    let cell = root().join("datasets/paper-cell/cell.toml");
    for out in [&a, &b] {
        let o = run(&[
            "synth",
            "--cell",
            cell.to_str().expect("utf8"),
            "--out",
            out.to_str().expect("utf8"),
            "--seed",
            "7",
            "--participants",
            "2",
            "--regular",
            "2",
            "--irregular",
            "4",
        ]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    }
    let (ta, tb) = (tree_bytes(&a), tree_bytes(&b));
    assert_eq!(
        ta.len(),
        2 * 6 * 2 + 2,
        "bags (metadata + mcap), cell and manifest"
    );
    assert!(ta == tb, "same seed, same bytes");
    let o = run(&["synth", "--out", a.to_str().expect("utf8")]);
    assert_eq!(code(&o), 1);
    assert!(stderr(&o).contains("--force"), "{}", stderr(&o));
    // The shipped dataset is what its documented command produces.
    let o = run(&["inspect", "--json", a.to_str().expect("utf8")]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
}

#[test]
fn shipped_datasets_are_reproducible_from_their_commands() {
    // The commands in datasets/README.md.
    for (name, extra) in [
        ("paper-cell", &[][..]),
        (
            "novice-cell",
            &[
                "--novice-spread",
                "2",
                "--novice-berth-m",
                "0.25",
                "--name",
                "novice-cell",
            ][..],
        ),
    ] {
        let d = tempfile::tempdir().expect("tmp");
        let out = d.path().join(name);
        let mut args = vec![
            "synth",
            "--cell",
            "datasets/paper-cell/cell.toml",
            "--out",
            out.to_str().expect("utf8"),
            "--seed",
            "1",
        ];
        args.extend_from_slice(extra);
        let o = run(&args);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        let shipped = tree_bytes(&root().join("datasets").join(name));
        let fresh = tree_bytes(&out);
        assert_eq!(
            shipped.len(),
            70 * 2 + 2,
            "{name}: 70 bags, cell and manifest"
        );
        assert!(
            shipped == fresh,
            "datasets/{name} differs from `coworker synth --seed 1 {extra:?}`; regenerate it"
        );
    }
    // The two share the cell file and the practised draws; habituation
    // changes the walks.
    let a = tree_bytes(&root().join("datasets/paper-cell"));
    let b = tree_bytes(&root().join("datasets/novice-cell"));
    let file = |t: &[(String, Vec<u8>)], f: &str| t.iter().find(|(n, _)| n == f).cloned();
    assert_eq!(file(&a, "cell.toml"), file(&b, "cell.toml"));
    assert_ne!(
        file(&a, "A/trial_01/trial_01_0.mcap"),
        file(&b, "A/trial_01/trial_01_0.mcap")
    );
}

/// The README's two set-up commands: the main job and the tests.
#[test]
fn readme_commands_work() {
    let readme = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    let block = readme
        .split("<!-- setup -->")
        .nth(1)
        .expect("README has a <!-- setup --> block");
    let cmds: Vec<&str> = block
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("cargo "))
        .collect();
    assert_eq!(cmds.len(), 2, "two set-up commands: {cmds:?}");
    let main = cmds[0]
        .strip_prefix("cargo run --release -- ")
        .expect("main command runs the binary");
    // The main job, into a temporary run directory instead of reports/.
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("run");
    let out_s = out.to_str().expect("utf-8 path");
    let mut args: Vec<&str> = main.split_whitespace().collect();
    args.extend(["--out", out_s]);
    let o = run(&args);
    // 3: finished with warnings (unfinished deliveries are reported, not hidden).
    assert!(
        matches!(code(&o), 0 | 3),
        "README main command `{}` failed: {}",
        cmds[0],
        stderr(&o)
    );
    assert!(!o.stdout.is_empty());
    // Piped, the main job ends with a short summary; the stages' lines are
    // in run.log.
    let printed = String::from_utf8_lossy(&o.stdout).lines().count()
        + String::from_utf8_lossy(&o.stderr).lines().count();
    // The verdict, the requirements and the headline (about 35 lines, not
    // the stages' hundreds).
    assert!(printed <= 36, "the main job printed {printed} lines");
    assert!(String::from_utf8_lossy(&o.stdout).starts_with("Overall: "));
    let log = std::fs::read_to_string(out.join("run.log")).expect("run.log");
    assert!(
        log.lines()
            .filter(|l| l.starts_with("predicted w="))
            .count()
            > 20,
        "run.log holds every simulation's line"
    );
    // What this build writes has the schemas of the frozen goldens (before
    // check_run_report edits run.json to test refusals).
    common::assert_run_matches_goldens(&out);
    check_run_report(&out);
    // The test command is what CI runs.
    let ci = std::fs::read_to_string(root().join(".ci/run")).expect(".ci/run");
    assert!(
        ci.contains(cmds[1]),
        ".ci/run does not run the README's test command `{}`",
        cmds[1]
    );
}

/// Rows of a report CSV table by column name.
fn csv_rows(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).expect("table");
    let mut lines = text.lines();
    let head: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(String::from)
        .collect();
    lines
        .map(|l| {
            head.iter()
                .cloned()
                .zip(l.split(',').map(String::from))
                .collect()
        })
        .collect()
}

/// The paper's findings that hold on the shipped dataset, as assertions
/// (the one that does not - predicted variance keeping the larger distance
/// over whole deliveries on most irregular trials - is measured and
/// reported in docs/findings.md; on the irregular walk itself it holds).
fn check_paper_findings(rep: &Path) {
    let num = |r: &std::collections::BTreeMap<String, String>, k: &str| -> f64 {
        r[k].parse().unwrap_or_else(|_| panic!("{k}: {:?}", r[k]))
    };
    // Fig. 10: a larger w keeps the worker farther away (mean over the
    // irregular test trials of the minimum end-point distance)...
    let w = csv_rows(&rep.join("tables/w_tradeoff.csv"));
    assert!(w.len() >= 3, "{w:?}");
    for pair in w.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        assert!(num(a, "w") < num(b, "w"));
        assert!(
            num(b, "mean_min_distance_irregular_m") > num(a, "mean_min_distance_irregular_m"),
            "w {} -> {}: distance does not grow",
            a["w"],
            b["w"]
        );
        // ...and a longer wait, counting unfinished deliveries up to the
        // worker's departure (the finished-only mean drops the longest waits).
        assert!(
            num(b, "mean_waiting_regular_censored_s") > num(a, "mean_waiting_regular_censored_s"),
            "w {} -> {}: censored waiting does not grow",
            a["w"],
            b["w"]
        );
    }
    // The predicted variance lets the arm deliver where the constant
    // Sigma_const = (0.1 m)^2 I holds it off: fewer unfinished deliveries and
    // shorter regular waiting.
    let modes = csv_rows(&rep.join("tables/modes.csv"));
    let m = |name: &str| modes.iter().find(|r| r["mode"] == name).expect(name);
    let (pv, cv) = (m("predicted"), m("constant-variance"));
    assert!(
        num(pv, "unfinished_deliveries") < num(cv, "unfinished_deliveries"),
        "{pv:?} {cv:?}"
    );
    assert!(num(pv, "mean_waiting_regular_s") < num(cv, "mean_waiting_regular_s"));
    // With the adaptive rollout (the default) no predicted-variance delivery
    // comes within the cell's separation on the test trials.
    assert_eq!(num(pv, "findings"), 0.0, "{pv:?}");
    // Against the baseline with Sigma_const matched to the predictor's own
    // regular-case variance (it delivers about as much), the predicted
    // variance keeps the larger smallest irregular distance, and the matched
    // baseline has separation findings where it has none (Fig. 18 in its
    // worst case; on most irregular trials the two end at the same delivery
    // pose, see docs/findings.md).
    let mv = m("constant-variance+matched");
    assert!(
        num(pv, "min_end_distance_irregular_m") > num(mv, "min_end_distance_irregular_m"),
        "{pv:?} {mv:?}"
    );
    assert!(num(mv, "findings") > 0.0, "{mv:?}");
    assert!(
        num(mv, "unfinished_deliveries") < 2.0 * num(pv, "unfinished_deliveries"),
        "the matched baseline delivers: {mv:?}"
    );
    // Fig. 18 on the irregular walk itself (Start -> Task 1 before the
    // worker's arrival, the handover after it left out): the predicted
    // variance holds the arm back from the irregularly walking worker on
    // most irregular trials against the matched baseline (paper Fig. 15:
    // "the robot moved away from the worker, and after the worker reached
    // the target position, the robot approached"). Over whole deliveries it
    // does not hold (see docs/findings.md).
    let fig18 = csv_rows(&rep.join("tables/min_distance_irregular.csv"));
    let walk: Vec<bool> = fig18
        .iter()
        .map(|r| match r["predicted_larger_matched_walk"].as_str() {
            "true" => true,
            "false" => false,
            other => panic!("walk comparison missing: {other:?} in {r:?}"),
        })
        .collect();
    let held = walk.iter().filter(|b| **b).count();
    assert!(
        walk.len() >= 10 && 2 * held > walk.len(),
        "predicted keeps the larger walk-phase distance on {held} of {}",
        walk.len()
    );
    // Figs. 12-14: the last regular trial waits less than the first (run on
    // the untrained system) for most participants, on the deliveries both
    // finished.
    let wt = csv_rows(&rep.join("tables/waiting_time.csv"));
    let mut by: std::collections::BTreeMap<(String, String), Vec<(String, f64)>> =
        Default::default();
    for r in &wt {
        if let Ok(v) = r["waiting_s"].parse::<f64>() {
            by.entry((r["participant"].clone(), r["trial"].clone()))
                .or_default()
                .push((r["segment"].clone(), v));
        }
    }
    let participants: std::collections::BTreeSet<String> =
        wt.iter().map(|r| r["participant"].clone()).collect();
    let mut fell = 0;
    for p in &participants {
        let (Some(first), Some(last)) = (
            by.get(&(p.clone(), "1".to_string())),
            by.get(&(p.clone(), "10".to_string())),
        ) else {
            panic!("{p}: trials 1 and 10 in the waiting table");
        };
        let pairs: Vec<(f64, f64)> = first
            .iter()
            .filter_map(|(s, a)| last.iter().find(|(t, _)| t == s).map(|(_, b)| (*a, *b)))
            .collect();
        assert!(pairs.len() >= 2, "{p}: {first:?} {last:?}");
        // Same deliveries on both sides, so sums compare as means do.
        let sum = |f: fn(&(f64, f64)) -> f64| pairs.iter().map(f).sum::<f64>();
        fell += usize::from(sum(|x| x.1) < sum(|x| x.0));
    }
    assert!(
        2 * fell > participants.len(),
        "waiting fell for {fell} of {}",
        participants.len()
    );
}

/// The report of a run carries the run's numbers; report refuses other
/// kinds and newer schemas; --compare and tune work on it.
fn check_run_report(out: &Path) {
    let rep = out.join("report");
    for f in [
        "index.html",
        "report.md",
        "tables/waiting_time.csv",
        "tables/waiting_time.parquet",
        "tables/findings.csv",
        "tables/w_tradeoff.md",
        "tables/min_distance_irregular.csv",
        "tables/abnormality.csv",
        "plots/w_distance.svg",
        "plots/min_distance_irregular_walk.svg",
        "plots/waiting_segment_1.svg",
    ] {
        assert!(rep.join(f).is_file(), "report lacks {f}");
    }
    // The report says which learner made the models (the main job: Alg. 2,
    // the default of `run`).
    let md = std::fs::read_to_string(rep.join("report.md")).expect("report.md");
    assert!(
        md.contains("Models learned: A, B, C, D, E by the paper's Alg. 2."),
        "no learner line in the report"
    );
    // The waiting-time table holds exactly the run's numbers: participant B's
    // regular test trial as written by simulate.
    let seg = std::fs::read_to_string(out.join("sim/B/test/segments.csv")).expect("segments");
    let wt = std::fs::read_to_string(rep.join("tables/waiting_time.csv")).expect("waiting table");
    let mut checked = 0;
    for line in seg.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        if c[0] != "predicted" || c[4] != "regular" {
            continue;
        }
        let want = c[10]
            .parse::<f64>()
            .map(|v| format!("{v:.3}"))
            .unwrap_or_default();
        let row = format!("B,{},{} -> {},{want},", c[3], c[5], c[6]);
        assert!(wt.contains(&row), "waiting table lacks {row:?}:\n{wt}");
        checked += 1;
    }
    assert!(checked >= 2, "B's regular test trial has deliveries");
    // Every finding is a real interval below the cell's separation.
    let find = std::fs::read_to_string(rep.join("tables/findings.csv")).expect("findings");
    for line in find.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        let d: f64 = c[8].parse().expect("min distance");
        assert!((0.0..0.3).contains(&d), "{line}");
    }
    check_paper_findings(&rep);
    let html = std::fs::read_to_string(rep.join("index.html")).expect("html");
    assert!(html.starts_with("<!DOCTYPE html>") && html.trim_end().ends_with("</html>"));
    assert_eq!(
        html.matches("<svg ").count(),
        html.matches("</svg>").count()
    );
    assert!(html.matches("<svg ").count() >= 8, "plots inline");
    assert!(html.contains("Overall: PASS") || html.contains("Overall: FAIL"));
    common::chromium_renders(&rep.join("index.html"));
    // Snapshots of the Markdown tables that carry no paths or times of day
    // (the run is deterministic: same seed, same numbers, on any thread count).
    for t in [
        "requirements",
        "headline",
        "w_tradeoff",
        "min_distance_irregular",
        "waiting_time",
        "safe_stops",
        "abnormality",
    ] {
        let md = std::fs::read_to_string(rep.join(format!("tables/{t}.md"))).expect("table");
        insta::assert_snapshot!(t, md);
    }
    // --compare against itself: every difference is zero.
    let cmp = out.join("cmp");
    let o = run(&[
        "report",
        out.to_str().expect("utf-8"),
        "--out",
        cmp.to_str().expect("utf-8"),
        "--compare",
        out.to_str().expect("utf-8"),
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let c = std::fs::read_to_string(cmp.join("tables/compare.csv")).expect("compare");
    for line in c.lines().skip(1) {
        let last = line.rsplit(',').next().expect("difference");
        assert!(
            last.is_empty() || last.parse::<f64>().expect("number") == 0.0,
            "{line}"
        );
    }
    // tune: the chosen w is one of the run's and the cell it writes loads.
    let cell = out.join("tuned.toml");
    let o = run(&[
        "tune",
        out.to_str().expect("utf-8"),
        "--require-min-distance",
        "0.05",
        "--out",
        cell.to_str().expect("utf-8"),
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o2 = run(&[
        "inspect",
        "--cell",
        cell.to_str().expect("utf-8"),
        "datasets/paper-cell/B/trial_10",
    ]);
    assert_eq!(code(&o2), 0, "tuned cell loads: {}", stderr(&o2));
    let o = run(&[
        "tune",
        out.to_str().expect("utf-8"),
        "--require-min-distance",
        "5",
        "--out",
        out.join("t2.toml").to_str().expect("utf-8"),
    ]);
    assert_eq!(code(&o), 1);
    assert!(
        stderr(&o).contains("no w of the run's sweep"),
        "{}",
        stderr(&o)
    );
    // An output never replaces an input, even with --force: the run's cell
    // copy (through a `..` path) and the dataset's cell it was run with.
    let before = std::fs::read(out.join("cell.toml")).expect("cell copy");
    for target in [
        out.join("models/../cell.toml"),
        root().join("datasets/paper-cell/cell.toml"),
    ] {
        let o = run(&[
            "tune",
            out.to_str().expect("utf-8"),
            "--require-min-distance",
            "0.05",
            "--force",
            "--out",
            target.to_str().expect("utf-8"),
        ]);
        assert_eq!(code(&o), 1, "{}", stderr(&o));
        assert!(stderr(&o).contains("is an input"), "{}", stderr(&o));
    }
    assert_eq!(std::fs::read(out.join("cell.toml")).expect("cell"), before);
    // A run.json of another kind, then of a newer schema, is refused by name.
    let runj = out.join("run.json");
    let text = std::fs::read_to_string(&runj).expect("run.json");
    std::fs::write(
        &runj,
        text.replace("\"coworker.run\"", "\"coworker.model\""),
    )
    .expect("write");
    let o = run(&["report", out.to_str().expect("utf-8")]);
    assert_eq!(code(&o), 1);
    assert!(
        stderr(&o).contains("run.json") && stderr(&o).contains("coworker.model"),
        "{}",
        stderr(&o)
    );
    std::fs::write(
        &runj,
        text.replace("\"schema_version\": 4", "\"schema_version\": 99"),
    )
    .expect("write");
    let o = run(&["report", out.to_str().expect("utf-8")]);
    assert_eq!(code(&o), 1);
    assert!(stderr(&o).contains("newer"), "{}", stderr(&o));
}

/// The whole chain is deterministic: the same dataset and seed give
/// byte-identical run directories (models, predictions, state files,
/// replays, tables, plots, the page), also with a different thread count.
#[test]
fn run_is_byte_identical_across_thread_counts() {
    let d = tempfile::tempdir().expect("tmp");
    let data = common::synth_tiny(d.path(), 5, 4, 1);
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    let out = d.path().join("run");
    let chain = |threads: &str| {
        let o = Command::new(BIN)
            // --force: the second run recomputes every stage instead of
            // skipping them as up to date.
            .args(["run", &s(&data), "--out", &s(&out), "--force"])
            .env("RAYON_NUM_THREADS", threads)
            .current_dir(root())
            .output()
            .expect("spawn");
        assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
        common::run_files(&out)
    };
    let one = chain("1");
    let two = chain("2");
    assert!(one.len() > 40, "{} files", one.len());
    assert_eq!(
        one.iter().map(|f| &f.0).collect::<Vec<_>>(),
        two.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    for (a, b) in one.iter().zip(&two) {
        assert!(
            a.1 == b.1,
            "{} differs between 1 and 2 threads",
            a.0.display()
        );
    }
}

/// `coworker settle` (the Fig. 10 setting): one row per sigma x offset x w,
/// the arm on its target without the potential, farther from the worker
/// with a larger w, and bad input refused naming the flag.
#[test]
fn settle_sweeps_the_fig_10_setting() {
    let d = tempfile::tempdir().expect("tmp");
    let out = d.path().join("settle.csv");
    let o = out.to_str().expect("utf8");
    let r = run(&[
        "settle",
        "--cell",
        "datasets/paper-cell/cell.toml",
        "--offsets",
        "0.15,0.45",
        "--w",
        "0,100",
        "--out",
        o,
    ]);
    assert_eq!(code(&r), 0, "{}", stderr(&r));
    let text = std::fs::read_to_string(&out).expect("csv");
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).expect(n);
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    // Two walk-ins (standing, 1.5 m) x two sigmas (the ridge's and
    // Sigma_const) x two offsets x two w.
    assert_eq!(rows.len(), 16, "{text}");
    let num = |r: &Vec<String>, n: &str| r[col(n)].parse::<f64>().expect(n);
    for r in &rows {
        let (w, offset) = (num(r, "w"), num(r, "offset_m"));
        let settled = num(r, "settled_end_worker_m");
        let walked = num(r, "walk_m") > 0.0;
        assert_eq!(num(r, "arrived_s") > 1.4, walked, "{r:?}");
        if w == 0.0 {
            assert!(num(r, "settled_end_target_m") < 0.01, "{r:?}");
            assert!(!r[col("delivered_s")].is_empty(), "{r:?}");
            assert!(num(r, "waiting_s") >= 0.0, "{r:?}");
        } else {
            assert!(settled > offset + 0.02, "w = {w} holds the arm off: {r:?}");
        }
    }
    let again = run(&["settle", "--out", o]);
    assert_eq!(code(&again), 1, "an existing --out is refused");
    assert!(stderr(&again).contains("--force"), "{}", stderr(&again));
    let bad = run(&["settle", "--position", "Nowhere", "--out", o, "--force"]);
    assert_eq!(code(&bad), 1);
    assert!(
        stderr(&bad).contains("Nowhere") && stderr(&bad).contains("Task 1"),
        "{}",
        stderr(&bad)
    );
}
