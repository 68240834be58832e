//! Planner speed on problems from the shipped dataset
//! (tests/fixtures/planner): one Newton solve cold (u = 0) and warm (from the
//! recorded receding-horizon guess) at T_o = 40 and 70, the same warm solve
//! with the basin guard's extra cold solve, one cost+gradient evaluation
//! (forward + adjoint pass), and 100 iterations of the paper's steepest descent.

use coworker::plan::solver::{
    newton, steepest_descent, Method, SolveOptions, Unlimited, Workspace,
};
use coworker::plan::{OwnedProblem, ProblemSpec};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector2;
use std::hint::black_box;

fn load(name: &str) -> OwnedProblem {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/planner")
        .join(name);
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("fixture")).expect("json");
    let spec: ProblemSpec = serde_json::from_value(doc["problem"].clone()).expect("spec");
    spec.unpack().expect("problem")
}

fn bench(c: &mut Criterion) {
    let o = SolveOptions::default();
    for (n, file) in [
        (40, "B_trial_14.problem_0011_n40.json"),
        (70, "B_trial_14.problem_0011_n70.json"),
    ] {
        let p = load(file);
        let prob = p.problem();
        let guess = p.guess.clone().expect("guess");
        let mut ws = Workspace::new(n);
        ws.resize(n);
        c.bench_function(&format!("newton cold T_o={n}"), |b| {
            b.iter(|| {
                ws.u.iter_mut().for_each(|u| *u = Vector2::zeros());
                black_box(newton(&prob, &mut ws, &o, &Unlimited))
            })
        });
        c.bench_function(&format!("newton warm T_o={n}"), |b| {
            b.iter(|| {
                ws.u.copy_from_slice(&guess);
                black_box(newton(&prob, &mut ws, &o, &Unlimited))
            })
        });
        c.bench_function(&format!("newton warm + basin guard T_o={n}"), |b| {
            b.iter(|| {
                ws.u.copy_from_slice(&guess);
                let w = newton(&prob, &mut ws, &o, &Unlimited);
                ws.u.iter_mut().for_each(|u| *u = Vector2::zeros());
                let c = newton(&prob, &mut ws, &o, &Unlimited);
                black_box((w, c))
            })
        });
        let mut x = vec![Default::default(); n + 1];
        let mut g = vec![Vector2::zeros(); n];
        c.bench_function(&format!("cost + adjoint gradient T_o={n}"), |b| {
            b.iter(|| {
                prob.rollout(&guess, &mut x);
                black_box(prob.gradient(&guess, &x, &mut g))
            })
        });
        let sd = SolveOptions {
            method: Method::SteepestDescent,
            max_iterations: 100,
            tolerance: 0.0,
            epsilon: 0.0,
            ..o
        };
        c.bench_function(&format!("steepest descent 100 iterations T_o={n}"), |b| {
            b.iter(|| {
                ws.u.copy_from_slice(&guess);
                black_box(steepest_descent(&prob, &mut ws, &sd, &Unlimited))
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
