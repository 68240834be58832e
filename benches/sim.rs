//! Closed-loop speed on one core: participant B's regular test trial
//! (trial_10, 15.9 s of walking at 33 Hz) simulated with the model learned
//! from B's trials 1-9 by Alg. 2 (as `run` learns it) - the predictor online (adaptive rollout), a planner
//! solve every sensor step (30 ms), the 1 kHz control and RK4 dynamics.
//! Real-time factor = 15.9 s / the time per iteration. Variants: the basin
//! guard every 5 sensor steps, every 10 (the default), every 20, and off.

use coworker::io::recording::{read_worker, ReadOptions};
use coworker::plan::receding::Planner;
use coworker::plan::solver::SolveOptions;
use coworker::plan::Avoidance;
use coworker::predict::gmr::RolloutMode;
use coworker::predict::model::{Adaptive, GmrForecaster, LearnSettings, Learner, Predictor};
use coworker::sim::{simulate, SimSettings};
use coworker::track::{prepare, Resampled};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use std::path::Path;

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/paper-cell");
    let cell = coworker::io::cell_file::load(&root.join("cell.toml")).expect("cell");
    let opts = ReadOptions::from_cell(&cell);
    let s = &cell.params().sensor;
    let load = |i: u32| -> Resampled {
        let w = read_worker(&root.join(format!("B/trial_{i:02}")), &opts).expect("trial");
        prepare(&w.samples, s.dt_s, s.max_gap_periods).0
    };
    // Alg. 2, the learner of `run` (the main job), not `learn`'s default.
    let settings = LearnSettings {
        learner: Learner::Paper,
        ..LearnSettings::default()
    };
    let mut model: Option<Predictor> = None;
    for i in 1..=9 {
        model = Some(
            Predictor::learn(model, &load(i), &cell, &settings)
                .expect("learn")
                .0,
        );
    }
    let predictor = model.expect("model");
    let track = load(10);
    let span = track.segments.iter().map(|g| g.points.len()).sum::<usize>() as f64 * track.dt_s;
    eprintln!("B/trial_10: {span:.2} s of track");
    let mut g = c.benchmark_group("simulate_B10");
    g.sample_size(10);
    for (name, guard, every) in [
        ("guard_every_5", true, 5),
        ("guard_every_10", true, 10),
        ("guard_every_20", true, 20),
        ("no_basin_guard", false, 5),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut f = Adaptive::new(GmrForecaster {
                    compiled: predictor.gmr.compile(1e-9).expect("compile"),
                    mode: RolloutMode::MomentMatching,
                });
                let mut planner =
                    Planner::new(&cell, Avoidance::Predicted, SolveOptions::closed_loop(), 0);
                planner.set_basin_guard(guard);
                planner.set_guard_every(every);
                black_box(
                    simulate(
                        &predictor,
                        &mut f,
                        &track,
                        &cell,
                        &mut planner,
                        &SimSettings::default(),
                    )
                    .expect("simulate"),
                )
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
