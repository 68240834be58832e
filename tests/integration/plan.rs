//! `coworker plan` at the process boundary on the shipped dataset.

use std::path::PathBuf;
use std::process::Command;

use crate::common;

const BIN: &str = env!("CARGO_BIN_EXE_coworker");

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn run(args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .args(args)
        .current_dir(root())
        .output()
        .expect("spawn")
}

#[test]
fn plan_writes_versioned_plan_and_solve_files() {
    let d = tempfile::tempdir().expect("tmp");
    let (models, out) = (d.path().join("m"), d.path().join("plan"));
    let o = run(&[
        "learn",
        "datasets/paper-cell",
        "--participant",
        "D",
        "--trials",
        "1-5",
        "--out",
        models.to_str().expect("utf8"),
    ]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let model = models.join("D/model_trial_05.json");
    let args = |extra: &[&str]| {
        let mut v = vec![
            "plan",
            "--model",
            model.to_str().expect("utf8"),
            "--dataset",
            "datasets/paper-cell",
            "--trials",
            "11",
            "--out",
            out.to_str().expect("utf8"),
        ];
        v.extend_from_slice(extra);
        v.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let a = args(&["--dump-problems", "200"]);
    let o = run(&a.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    let code = o.status.code();
    assert!(
        code == Some(0) || code == Some(3),
        "{code:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("D/11"), "{stdout}");
    for (fresh, golden) in [
        ("D/trial_11.plan.parquet", "plan-v1.parquet"),
        ("D/trial_11.solves.parquet", "plan-solves-v1.parquet"),
        ("plan-summary.json", "plan-summary-v1.json"),
    ] {
        common::assert_schema_matches_golden(&out.join(fresh), golden);
    }

    let plan =
        coworker::io::table::read_parquet(&out.join("D/trial_11.plan.parquet"), "coworker.plan", 1)
            .expect("plan file");
    let solves = coworker::io::table::read_parquet(
        &out.join("D/trial_11.solves.parquet"),
        "coworker.plan-solves",
        1,
    )
    .expect("solves file");
    // A wrong kind is refused.
    assert!(coworker::io::table::read_parquet(
        &out.join("D/trial_11.plan.parquet"),
        "coworker.plan-solves",
        1
    )
    .is_err());
    let n = solves.height();
    assert!(n > 300, "{n} solves");
    // Rows per solve: T_o + 1.
    let t_o = solves.column("t_o_steps").expect("t_o").u32().expect("u32");
    let rows: u64 = (0..t_o.len())
        .map(|i| u64::from(t_o.get(i).expect("t_o")) + 1)
        .sum();
    assert_eq!(plan.height() as u64, rows);
    // Nearly every solve converged; none is left without a termination reason.
    let term = solves
        .column("termination")
        .expect("termination")
        .str()
        .expect("str");
    let ok = (0..term.len())
        .filter(|&i| matches!(term.get(i), Some("converged") | Some("gradient")))
        .count();
    assert!(ok * 100 >= n * 99, "{ok} of {n} converged");
    // Cost parts add up to the total.
    let col = |c: &str| solves.column(c).expect(c).f64().expect("f64").clone();
    let p5 = col("cost_joint_limit");
    let (tot, p1, p2, p3, p4) = (
        col("cost_total"),
        col("cost_terminal"),
        col("cost_velocity"),
        col("cost_acceleration"),
        col("cost_potential"),
    );
    for i in 0..n {
        let s = p1.get(i).expect("value")
            + p2.get(i).expect("value")
            + p3.get(i).expect("value")
            + p4.get(i).expect("value")
            + p5.get(i).expect("value");
        assert!((s - tot.get(i).expect("value")).abs() <= 1e-9 * s.abs().max(1.0));
    }
    // Without --timings there is no wall-time column: the files are reproducible.
    assert!(solves.column("wall_s").is_err());
    // Problems were dumped for the IPOPT reference and parse back.
    let dumped: Vec<_> = std::fs::read_dir(out.join("D"))
        .expect("dir")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("problem_"))
        .collect();
    assert!(!dumped.is_empty());
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dumped[0].path()).expect("read"))
            .expect("json");
    assert_eq!(doc["format"], "coworker.plan-problem");
    let spec: coworker::plan::ProblemSpec =
        serde_json::from_value(doc["problem"].clone()).expect("spec");
    spec.unpack().expect("valid");

    // Existing outputs are not replaced without --force; a rerun gives identical bytes.
    let before = std::fs::read(out.join("D/trial_11.solves.parquet")).expect("read");
    let o = run(&a.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    let a = args(&["--force"]);
    let o = run(&a.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    assert!(matches!(o.status.code(), Some(0) | Some(3)));
    assert_eq!(
        std::fs::read(out.join("D/trial_11.solves.parquet")).expect("read"),
        before,
        "deterministic"
    );

    // Bad flags are errors, not panics.
    let a = args(&["--force", "--w=-1"]);
    let o = run(&a.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--w"));
}
