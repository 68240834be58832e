//! Solves dumped planner problems (`coworker plan --dump-problems`) with
//! coworker's solvers and prints one JSON line per problem: the Newton method
//! cold (from u = 0) and warm (from the recorded guess), and the paper's
//! steepest descent given 1 ms and 30 ms. The Rust side of
//! scripts/bench_planner.py, which times CasADi + IPOPT on the same files.
//!
//! usage: cargo run --release --example solve_spec -- [--repeat K] PROBLEM.json...

use coworker::plan::solver::{
    solve, Budget, Clock, Deadline, Method, SolveOptions, Unlimited, Workspace,
};
use coworker::plan::{OwnedProblem, ProblemSpec};
use std::time::Instant;

struct Wall(Instant);
impl Clock for Wall {
    fn now_s(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }
}

fn run(
    p: &OwnedProblem,
    o: &SolveOptions,
    guess: bool,
    budget: &dyn Budget,
) -> (f64, usize, String) {
    let mut ws = Workspace::new(p.n);
    ws.resize(p.n);
    if let (true, Some(g)) = (guess, &p.guess) {
        ws.u.copy_from_slice(g);
    }
    let s = solve(&p.problem(), &mut ws, o, budget);
    (
        s.cost.total(),
        s.iterations,
        s.termination.name().to_string(),
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut repeat = 20;
    if let Some(i) = args.iter().position(|a| a == "--repeat") {
        repeat = args.get(i + 1).ok_or("--repeat K")?.parse()?;
        args.drain(i..i + 2);
    }
    let clock = Wall(Instant::now());
    let newton = SolveOptions {
        max_iterations: 500,
        ..SolveOptions::default()
    };
    let sd = SolveOptions {
        method: Method::SteepestDescent,
        max_iterations: usize::MAX,
        tolerance: 0.0,
        ..SolveOptions::default()
    };
    for path in &args {
        let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path)?)?;
        let spec: ProblemSpec = serde_json::from_value(doc.get("problem").cloned().unwrap_or(doc))?;
        let p = spec.unpack()?;
        let mut line = serde_json::json!({"file": path, "n": p.n});
        for (name, guess) in [("newton_cold", false), ("newton_warm", true)] {
            if guess && p.guess.is_none() {
                continue;
            }
            let mut times = Vec::new();
            let mut res = (0.0, 0, String::new());
            for _ in 0..repeat.max(1) {
                let t = Instant::now();
                res = run(&p, &newton, guess, &Unlimited);
                times.push(t.elapsed().as_secs_f64());
            }
            times.sort_by(f64::total_cmp);
            line[name] = serde_json::json!({"cost": res.0, "iterations": res.1, "termination": res.2, "median_ms": times[times.len() / 2] * 1e3, "min_ms": times[0] * 1e3});
        }
        for (name, ms) in [("sd_1ms", 1.0), ("sd_30ms", 30.0)] {
            let until_s = clock.now_s() + ms / 1e3;
            let (cost, it, term) = run(
                &p,
                &sd,
                p.guess.is_some(),
                &Deadline {
                    clock: &clock,
                    until_s,
                },
            );
            line[name] = serde_json::json!({"cost": cost, "iterations": it, "termination": term});
        }
        println!("{line}");
    }
    Ok(())
}
