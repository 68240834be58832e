//! The GMR conditional and the paper's rollout against the Python `gmr`
//! package (tests/fixtures/gmr, made by make_gmr_fixture.py with gmr 2.0.3).

use coworker::predict::gmr::{Component, Gmr, GmrFrame, RolloutMode, Step};
use nalgebra::Vector2;
use serde_json::Value;

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn recent(hist: &[f64]) -> Vec<Vector2<f64>> {
    hist.chunks(2).map(|c| Vector2::new(c[0], c[1])).collect()
}

#[test]
fn conditional_and_rollout_match_python_gmr() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/gmr/fixture.json"
    );
    let f: Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("fixture")).expect("json");
    let d = f["d"].as_u64().expect("d") as usize;
    let components = f["components"]
        .as_array()
        .expect("components")
        .iter()
        .map(|c| Component {
            pi: c["pi"].as_f64().expect("pi"),
            mean: floats(&c["mean"]),
            cov: floats(&c["cov"]),
        })
        .collect();
    let g = Gmr {
        d,
        frame: GmrFrame::Absolute,
        smoothing: 1,
        smoothing_residual_m2: 0.0,
        components,
    };
    let mut c = g.compile(0.0).expect("compile");
    let mut worst: f64 = 0.0;
    for q in f["queries"].as_array().expect("queries") {
        let s = c.conditional(&recent(&floats(&q["hist"])));
        let (m, cov) = (floats(&q["mean"]), floats(&q["cov"]));
        worst = worst
            .max((s.mean.x - m[0]).abs())
            .max((s.mean.y - m[1]).abs());
        for (k, v) in [s.cov[(0, 0)], s.cov[(0, 1)], s.cov[(1, 0)], s.cov[(1, 1)]]
            .iter()
            .enumerate()
        {
            worst = worst.max((v - cov[k]).abs());
        }
    }
    assert!(worst < 1e-9, "conditional differs from gmr by {worst:e}");
    let r = &f["rollout"];
    let mut out = vec![Step::default(); 70];
    c.rollout(&recent(&floats(&r["hist"])), RolloutMode::Paper, &mut out);
    let mut worst_r: f64 = 0.0;
    for (k, (m, cv)) in r["means"]
        .as_array()
        .expect("means")
        .iter()
        .zip(r["covs"].as_array().expect("covs"))
        .enumerate()
    {
        let (m, cv) = (floats(m), floats(cv));
        let s = &out[k];
        worst_r = worst_r
            .max((s.mean.x - m[0]).abs())
            .max((s.mean.y - m[1]).abs())
            .max((s.cov[(0, 0)] - cv[0]).abs())
            .max((s.cov[(1, 1)] - cv[3]).abs());
    }
    // Rounding differences compound over 70 fed-back steps (see the fixture README).
    assert!(
        worst_r < 1e-9,
        "70-step rollout differs from gmr by {worst_r:e}"
    );
    eprintln!("max |coworker - gmr|: conditional {worst:e}, 70-step rollout {worst_r:e}");
}
