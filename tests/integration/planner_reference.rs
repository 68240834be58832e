//! coworker's Newton solver against CasADi + IPOPT optima on problems dumped
//! from the shipped dataset (tests/fixtures/planner, written by
//! scripts/bench_planner.py --fixtures: each problem with IPOPT's optimum from
//! u = 0 and from the recorded warm guess, multiple shooting with slacks,
//! tol 1e-10).

use coworker::plan::solver::{newton, SolveOptions, Unlimited, Workspace};
use coworker::plan::ProblemSpec;

struct Case {
    name: String,
    n: usize,
    ipopt_cold: f64,
    ipopt_best: f64,
    cold: f64,
    warm: Option<f64>,
}

fn cases() -> Vec<Case> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/planner");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("fixture dir")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    files.sort();
    assert!(files.len() >= 20, "fixtures present: {}", files.len());
    let o = SolveOptions {
        max_iterations: 500,
        ..SolveOptions::default()
    };
    files
        .iter()
        .map(|f| {
            let doc: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(f).expect("read")).expect("json");
            let spec: ProblemSpec = serde_json::from_value(doc["problem"].clone()).expect("spec");
            let owned = spec.unpack().expect("valid problem");
            let p = owned.problem();
            let mut ws = Workspace::new(spec.n);
            ws.resize(spec.n);
            let s = newton(&p, &mut ws, &o, &Unlimited);
            assert!(s.termination.converged(), "{}: {s:?}", f.display());
            let warm = owned.guess.as_ref().map(|g| {
                let mut ws = Workspace::new(spec.n);
                ws.resize(spec.n);
                ws.u.copy_from_slice(g);
                let s = newton(&p, &mut ws, &o, &Unlimited);
                assert!(s.termination.converged(), "{} warm: {s:?}", f.display());
                s.cost.total()
            });
            Case {
                name: f.file_name().expect("name").to_string_lossy().into_owned(),
                n: spec.n,
                ipopt_cold: doc["ipopt_cold"]["cost"].as_f64().expect("cost"),
                ipopt_best: doc["ipopt_optimum"].as_f64().expect("optimum"),
                cold: s.cost.total(),
                warm,
            }
        })
        .collect()
}

#[test]
fn newton_reaches_ipopt_optima() {
    let cs = cases();
    let rel = |a: f64, b: f64| (a - b) / b.abs();
    let mut best_ok = 0;
    let mut cold_ok = 0;
    for c in &cs {
        let best = c.warm.map_or(c.cold, |w| w.min(c.cold));
        let g_best = rel(best, c.ipopt_best);
        let g_cold = rel(c.cold, c.ipopt_cold);
        println!(
            "{:45} N {:2}: best-of-two gap {g_best:+.2e}, cold vs IPOPT cold {g_cold:+.2e}",
            c.name, c.n
        );
        best_ok += usize::from(g_best <= 1e-4);
        cold_ok += usize::from(g_cold <= 1e-4);
    }
    // Non-convex: a start can lead to another local optimum. Measured when the
    // fixtures were made: best-of-two (the planner's basin guard) within 1e-4
    // of IPOPT's best (of its two starts) on 28 of 29 (the other +7.9e-3, in
    // the basin IPOPT's warm start also found), cold from u = 0 against IPOPT
    // from u = 0 on 28 of 29; on two problems coworker's optimum is 5 % below
    // IPOPT's.
    let n = cs.len();
    assert!(
        best_ok * 100 >= n * 95,
        "best-of-two within 1e-4 on {best_ok}/{n}"
    );
    assert!(cold_ok * 100 >= n * 85, "cold within 1e-4 on {cold_ok}/{n}");
}
