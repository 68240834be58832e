//! Degenerate data: a worker standing still for a whole trial, a trial with
//! one sample, identical samples, coordinates far from the origin, a cell
//! whose target is out of reach, a covariance that collapses. What must hold:
//! no NaN or inf in any model or output, and a clear error where the input
//! cannot support the computation (property tests, then the CLI).

use coworker::cell::CellParams;
use coworker::io::{cdr, cell_file, model_file::ModelFile, rosbag2};
use coworker::predict::gmr::{Gmr, RolloutMode, Step};
use coworker::predict::model::{LearnSettings, ModelError, Predictor};
use coworker::track::{prepare, Resampled, Sample};
use nalgebra::Vector2;
use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_coworker");

fn track(samples: &[Sample]) -> Resampled {
    prepare(samples, 0.03, 5.0).0
}

/// Every number of a GMR finite, every covariance SPD, the weights a distribution.
fn assert_sound(g: &Gmr) {
    g.validate().expect("sound model");
    let s: f64 = g.components.iter().map(|c| c.pi).sum();
    assert!((s - 1.0).abs() < 1e-9, "weights sum to {s}");
}

/// A 70-step moment-matching rollout from `recent` is finite with SPD covariances.
fn assert_rollout_finite(g: &Gmr, recent: Vector2<f64>) {
    let mut c = g.compile(1e-9).expect("compile");
    let hist = vec![recent; c.history_len()];
    let mut out = [Step::default(); 70];
    c.rollout(&hist, RolloutMode::MomentMatching, &mut out);
    for (k, s) in out.iter().enumerate() {
        assert!(
            s.mean.iter().chain(s.cov.iter()).all(|v| v.is_finite()),
            "step {k}: {s:?}"
        );
        assert!(s.cov.cholesky().is_some(), "step {k}: covariance not SPD");
    }
}

/// A walk along the bench and back with a pause, 33 Hz.
fn walk(offset: Vector2<f64>, n: usize) -> Vec<Sample> {
    (0..n)
        .map(|i| {
            let t = i as f64 * 0.03;
            let u = (t * 0.9).sin();
            Sample {
                t_s: t,
                x: offset.x + 1.2 * u,
                y: offset.y + 0.9 + 0.1 * (t * 2.3).cos(),
            }
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// A worker standing still (exactly, or with sensor noise) anywhere,
    /// for any length: learning either gives a sound model whose rollout is
    /// finite, or a clear error saying what is missing. Never NaN.
    #[test]
    fn standing_still_gives_a_sound_model_or_a_clear_error(
        x in -1.0e5f64..1.0e5, y in -1.0e5f64..1.0e5,
        n in 1usize..400, noise in prop_oneof![Just(0.0), 1e-6f64..1e-3],
    ) {
        let cell = CellParams::default().check().expect("cell");
        let samples: Vec<Sample> = (0..n)
            .map(|i| {
                let k = i as f64;
                Sample { t_s: k * 0.03, x: x + noise * (k * 1.7).sin(), y: y + noise * (k * 2.9).cos() }
            })
            .collect();
        let tr = track(&samples);
        match Predictor::learn(None, &tr, &cell, &LearnSettings::default()) {
            Ok((p, _)) => {
                assert_sound(&p.gmr);
                assert_rollout_finite(&p.gmr, Vector2::new(x, y));
                // And an online update with the same still data stays sound.
                let (q, _) = Predictor::learn(Some(p), &tr, &cell, &LearnSettings::default())
                    .expect("update");
                assert_sound(&q.gmr);
                assert_rollout_finite(&q.gmr, Vector2::new(x, y));
            }
            Err(e) => {
                let m = e.to_string();
                prop_assert!(m.contains("need at least"), "unclear error: {m}");
                prop_assert!(n < 100, "{n} still samples refused: {m}");
            }
        }
    }

    /// Learning is translation-equivariant: the same walk 100 km away gives
    /// the same prediction moved by the offset (the covariances are centred
    /// sums, not E[xx'] - mm', so nothing cancels catastrophically).
    #[test]
    fn far_from_the_origin_predicts_the_same_motion(
        ox in -1.0e5f64..1.0e5, oy in -1.0e5f64..1.0e5,
    ) {
        let cell = CellParams::default().check().expect("cell");
        let off = Vector2::new(ox, oy);
        let s = LearnSettings::default();
        let (a, _) = Predictor::learn(None, &track(&walk(Vector2::zeros(), 600)), &cell, &s).expect("near");
        let (b, _) = Predictor::learn(None, &track(&walk(off, 600)), &cell, &s).expect("far");
        assert_sound(&b.gmr);
        let hist: Vec<Vector2<f64>> = (0..3).map(|k| Vector2::new(0.3 - 0.02 * k as f64, 0.95)).collect();
        let far: Vec<Vector2<f64>> = hist.iter().map(|h| h + off).collect();
        let (mut ca, mut cb) = (a.gmr.compile(1e-9).expect("a"), b.gmr.compile(1e-9).expect("b"));
        let mut oa = [Step::default(); 70];
        let mut ob = [Step::default(); 70];
        ca.rollout(&hist, RolloutMode::MomentMatching, &mut oa);
        cb.rollout(&far, RolloutMode::MomentMatching, &mut ob);
        for (k, (p, q)) in oa.iter().zip(&ob).enumerate() {
            let dm = (q.mean - off - p.mean).norm();
            prop_assert!(dm < 1e-4, "step {k}: means differ by {dm} m");
            let dc = (q.cov - p.cov).norm() / p.cov.norm();
            prop_assert!(dc < 1e-3, "step {k}: covariances differ by {dc} (relative)");
        }
    }

    /// Raw samples with any values (NaN, inf, huge, repeated, backwards)
    /// never yield a non-finite grid point.
    #[test]
    fn any_raw_samples_give_finite_grid_points(
        raw in proptest::collection::vec(
            (prop_oneof![0.0f64..100.0, Just(f64::NAN), Just(1.0)],
             prop_oneof![-1e6f64..1e6, Just(f64::NAN), Just(f64::INFINITY), Just(2.5e288), Just(0.0)],
             prop_oneof![-10.0f64..10.0, Just(f64::NEG_INFINITY)]),
            0..200),
    ) {
        let samples: Vec<Sample> = raw.iter().map(|&(t, x, y)| Sample { t_s: t, x, y }).collect();
        let (r, issues) = prepare(&samples, 0.03, 5.0);
        for seg in &r.segments {
            prop_assert!(seg.t0_s.is_finite());
            prop_assert!(seg.points.iter().all(|p| p[0].is_finite() && p[1].is_finite()));
        }
        if r.len() < 2 {
            prop_assert!(issues.iter().any(|i| i.is_warning()), "{issues:?}");
        }
    }
}

#[test]
fn one_sample_and_identical_samples_are_clear_errors() {
    let cell = CellParams::default().check().expect("cell");
    let one = [Sample {
        t_s: 0.0,
        x: 0.5,
        y: 1.0,
    }];
    let same = vec![one[0]; 500];
    for raw in [&one[..], &same[..], &[][..]] {
        let (r, issues) = prepare(raw, 0.03, 5.0);
        assert!(r.len() <= 1);
        assert!(
            issues.iter().any(|i| i.message.contains("usable sample")),
            "{issues:?}"
        );
        let e = Predictor::learn(None, &r, &cell, &LearnSettings::default())
            .expect_err("nothing to learn from");
        assert!(matches!(e, ModelError::Gmr(_)), "{e}");
        assert!(e.to_string().contains("need at least"), "{e}");
    }
}

#[test]
fn a_target_out_of_reach_is_a_cell_error_naming_the_key() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/paper-cell/cell.toml"),
    )
    .expect("cell");
    // Shorter links: the delivery targets are beyond l1 + l2.
    assert!(text.contains("link_lengths_m = [0.6, 0.5]"));
    let far = text.replacen(
        "link_lengths_m = [0.6, 0.5]",
        "link_lengths_m = [0.3, 0.25]",
        1,
    );
    let e = cell_file::parse(&far, Path::new("far.toml"))
        .expect_err("out of reach")
        .to_string();
    assert!(
        e.starts_with("far.toml: ") && e.contains("outside the reach"),
        "{e}"
    );
}

fn bag(dir: &Path, name: &str, samples: &[(f64, f64)]) -> PathBuf {
    let p = dir.join(name);
    let msgs: Vec<(usize, u64, Vec<u8>)> = samples
        .iter()
        .enumerate()
        .map(|(i, &(x, y))| {
            let t = 1_700_000_000_000_000_000u64 + i as u64 * 30_000_000;
            let (sec, nanosec) = cdr::ns_to_time(t as i64);
            let payload = cdr::encode_point_stamped(&cdr::PointStamped {
                header: cdr::Header {
                    sec,
                    nanosec,
                    frame_id: "cell".into(),
                },
                point: [x, y, 0.0],
            });
            (0, t, payload)
        })
        .collect();
    let topic = rosbag2::TopicSpec {
        name: "/worker/position".into(),
        type_name: "geometry_msgs/msg/PointStamped".into(),
        definition: cdr::schema::POINT_STAMPED.into(),
    };
    rosbag2::write_bag(&p, &[topic], &msgs).expect("bag");
    p
}

fn dataset(dir: &Path, trials: &[(&str, u32, &str)]) -> PathBuf {
    let cell = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/paper-cell/cell.toml");
    std::fs::copy(cell, dir.join("cell.toml")).expect("cell");
    let mut m = String::from(
        "format = \"coworker.manifest\"\nschema_version = 1\nname = \"degenerate\"\ncell = \"cell.toml\"\n",
    );
    for (p, i, path) in trials {
        m.push_str(&format!(
            "\n[[trial]]\nparticipant = \"{p}\"\nindex = {i}\nlabel = \"regular\"\nrole = \"learn\"\npath = \"{path}\"\n"
        ));
    }
    std::fs::write(dir.join("manifest.toml"), m).expect("manifest");
    dir.to_owned()
}

#[test]
fn cli_learns_a_standing_worker_soundly_and_refuses_a_one_sample_trial() {
    let d = tempfile::tempdir().expect("tmp");
    let still: Vec<(f64, f64)> = (0..400).map(|_| (0.6, 0.9)).collect();
    bag(d.path(), "still_1", &still);
    bag(d.path(), "still_2", &still);
    bag(d.path(), "one", &[(0.6, 0.9)]);
    let ds = dataset(
        d.path(),
        &[("S", 1, "still_1"), ("S", 2, "still_2"), ("O", 1, "one")],
    );
    let out = d.path().join("models");
    let run = |p: &str| {
        Command::new(BIN)
            .args([
                "learn",
                ds.to_str().expect("utf8"),
                "--participant",
                p,
                "--out",
            ])
            .arg(&out)
            .output()
            .expect("spawn")
    };
    let o = run("S");
    assert!(
        matches!(o.status.code(), Some(0 | 3)),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    for k in [1, 2] {
        let f = out.join(format!("S/model_trial_{k:02}.json"));
        let text = std::fs::read_to_string(&f).expect("model");
        assert!(
            !text.contains("NaN") && !text.contains("null"),
            "{}",
            f.display()
        );
        let m = ModelFile::read(&f).expect("loads");
        assert_sound(&m.gmr);
        assert_rollout_finite(&m.gmr, Vector2::new(0.6, 0.9));
    }
    let o = run("O");
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("one") && e.contains("need at least"), "{e}");
    assert!(
        !out.join("O").exists(),
        "nothing written for a refused trial"
    );
}
