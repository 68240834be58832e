//! Predictor speed: the 70-step rollout with mean and covariance (M = 20,
//! d = 4), and one online update with a trial's samples.

use coworker::predict::gmr::{
    joint_samples, EmParams, Gmr, GmrFrame, OnlineParams, RolloutMode, Step,
};
use coworker::predict::robust::{self, RobustParams, RobustState};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{DMatrix, Vector2};
use rand::{Rng, SeedableRng};

/// Walking-like joint samples: `runs` straight walks of 60 steps with noise.
fn data_in(seed: u64, runs: usize, d: usize, frame: GmrFrame) -> DMatrix<f64> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut flat = Vec::new();
    let mut n = 0;
    for _ in 0..runs {
        let v = Vector2::new(rng.gen_range(-1.2..1.2), rng.gen_range(-0.6..0.6));
        let o = Vector2::new(rng.gen_range(-1.0..1.0), rng.gen_range(0.5..1.5));
        let pts: Vec<[f64; 2]> = (0..60)
            .map(|t| {
                let p = o + v * (t as f64 * 0.03);
                [
                    p.x + rng.gen_range(-0.01..0.01),
                    p.y + rng.gen_range(-0.01..0.01),
                ]
            })
            .collect();
        n += joint_samples(&pts, d, frame, &mut flat);
    }
    DMatrix::from_column_slice(2 * d, n, &flat)
}

fn data(seed: u64, runs: usize, d: usize) -> DMatrix<f64> {
    data_in(seed, runs, d, GmrFrame::Absolute)
}

fn model(m: usize) -> (Gmr, DMatrix<f64>) {
    model_in(m, GmrFrame::Absolute)
}

fn model_in(m: usize, frame: GmrFrame) -> (Gmr, DMatrix<f64>) {
    let x = data_in(1, 150, 4, frame);
    let mut g = Gmr::init_kmeans(4, &x, m, 7, 1e-6).expect("init");
    g.frame = frame;
    g.batch_em(
        &x,
        &EmParams {
            ridge: 1e-6,
            max_iter: 30,
            tol: 1e-8,
        },
    )
    .expect("em");
    (g, x)
}

fn rollout(c: &mut Criterion) {
    let (g, _) = model(20);
    let mut compiled = g.compile(1e-9).expect("compile");
    let recent = [
        Vector2::new(0.09, 1.0),
        Vector2::new(0.06, 1.0),
        Vector2::new(0.03, 1.0),
    ];
    let mut out = [Step::default(); 70];
    let mut grp = c.benchmark_group("rollout_m20_d4_70");
    for mode in [RolloutMode::Paper, RolloutMode::MomentMatching] {
        grp.bench_function(format!("{mode:?}"), |b| {
            b.iter(|| {
                compiled.rollout(std::hint::black_box(&recent), mode, &mut out);
                out[69].cov[(0, 0)]
            })
        });
    }
    // The velocity frame (displacements): d positions of history, and the
    // position's covariance carried beside the displacement history.
    let (gv, _) = model_in(20, GmrFrame::Velocity);
    let mut cv = gv.compile(1e-9).expect("compile");
    let recent_v = [
        Vector2::new(0.12, 1.0),
        Vector2::new(0.09, 1.0),
        Vector2::new(0.06, 1.0),
        Vector2::new(0.03, 1.0),
    ];
    for mode in [RolloutMode::Paper, RolloutMode::MomentMatching] {
        grp.bench_function(format!("Velocity{mode:?}"), |b| {
            b.iter(|| {
                cv.rollout(std::hint::black_box(&recent_v), mode, &mut out);
                out[69].cov[(0, 0)]
            })
        });
    }
    grp.finish();
}

fn online_update(c: &mut Criterion) {
    let (g, _) = model(20);
    // One trial: about 550 samples at 33 Hz.
    let trial = data(9, 10, 4);
    let p = OnlineParams {
        beta: 0.8,
        alpha: 0.05,
        pi_ini: 0.05,
        sigma_ini: 0.05,
        ridge: 1e-6,
        deletion: true,
    };
    let mut grp = c.benchmark_group("learn");
    grp.sample_size(20);
    grp.bench_function(
        format!("online_update_{}_samples_m20_d4", trial.ncols()),
        |b| {
            b.iter_batched(
                || g.clone(),
                |mut g| g.online_update(&trial, 5, &p).expect("update"),
                criterion::BatchSize::SmallInput,
            )
        },
    );
    // Batch EM on 20 cycles' worth of 8-D samples (about 8.9 k), M = 20, as sklearn is timed.
    let big = data(3, 155, 4);
    // The same samples for scripts/bench_sklearn_em.py (one row per sample).
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data/em-samples.csv");
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).expect("mkdir");
    }
    let rows: Vec<String> = big
        .column_iter()
        .map(|c| {
            c.iter()
                .map(|v| format!("{v:?}"))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect();
    std::fs::write(&path, rows.join("\n") + "\n").expect("write samples");
    {
        let mut g = Gmr::init_kmeans(4, &big, 20, 1, 1e-6).expect("init");
        let trace = g
            .batch_em(
                &big,
                &EmParams {
                    ridge: 1e-6,
                    max_iter: 100,
                    tol: 1e-3,
                },
            )
            .expect("em");
        eprintln!(
            "batch EM: {} iterations, final mean log-likelihood {:.4}",
            trace.len(),
            trace[trace.len() - 1]
        );
    }
    grp.bench_function(
        format!("batch_em_{}_samples_m20_d4_100iter", big.ncols()),
        |b| {
            b.iter(|| {
                let mut g = Gmr::init_kmeans(4, &big, 20, 1, 1e-6).expect("init");
                g.batch_em(
                    &big,
                    &EmParams {
                        ridge: 1e-6,
                        max_iter: 100,
                        tol: 1e-3,
                    },
                )
                .expect("em")
            })
        },
    );
    grp.finish();
}

/// One update of the robust learner (the default of `learn`) with a
/// 600-sample trial: on paths it knows (12 and 24 units, the budget), and
/// on a trial of a new path 5 m away, where the buffer fills and candidate
/// units are fitted and tested (its worst case).
fn robust_update(c: &mut Criterion) {
    let p = RobustParams {
        ridge: 4e-4,
        ..RobustParams::default()
    };
    let trial = data(9, 11, 4);
    let mut far = trial.clone();
    for mut col in far.column_iter_mut() {
        for (r, v) in col.iter_mut().enumerate() {
            if r % 2 == 0 {
                *v += 5.0;
            }
        }
    }
    let mut grp = c.benchmark_group("learn");
    grp.sample_size(20);
    for (m, what, t) in [
        (12, "known", &trial),
        (24, "known", &trial),
        (12, "new_path", &far),
    ] {
        let (g, x) = model(m);
        let state = RobustState {
            n_eff: x.ncols() as f64,
            buffer: Vec::new(),
        };
        grp.bench_function(
            format!("robust_update_{}_samples_m{m}_d4_{what}", t.ncols()),
            |b| {
                b.iter_batched(
                    || (g.clone(), state.clone()),
                    |(mut g, mut s)| robust::update(&mut g, &mut s, t, &p).expect("update"),
                    criterion::BatchSize::SmallInput,
                )
            },
        );
    }
    grp.finish();
}

criterion_group!(benches, rollout, online_update, robust_update);
criterion_main!(benches);
