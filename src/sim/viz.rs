//! Replay frames of a closed-loop run for Foxglove, pure: what the sensor
//! saw, what the predictor predicted, what the planner planned and where the
//! arm was at each sensor step, turned into `foxglove.SceneUpdate` and
//! `foxglove.Log` messages (JSON encoding). The MCAP file is written by
//! [`crate::io::viz_mcap`].

use nalgebra::{Matrix2, Vector2};
use serde_json::{json, Value};

/// One sensor step of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct VizFrame {
    /// Time since the recording's first sample, s.
    pub t_s: f64,
    /// Observed worker position, m.
    pub worker: Vector2<f64>,
    /// Predicted worker Gaussians (every few steps of the horizon): mean, covariance.
    pub prediction: Vec<(Vector2<f64>, Matrix2<f64>)>,
    /// Planned end-point path of this step's solve (empty without a solve).
    pub plan: Vec<Vector2<f64>>,
    /// Arm base, elbow and end point at the step, m.
    pub arm: [Vector2<f64>; 3],
    /// The target the robot is moving to, if any.
    pub target: Option<Vector2<f64>>,
    /// Robot state name (idle, delivering, returning).
    pub state: &'static str,
    /// Safe stop active.
    pub safe_stop: bool,
}

/// A message for the event log.
#[derive(Debug, Clone, PartialEq)]
pub struct VizEvent {
    /// Time, s.
    pub t_s: f64,
    /// foxglove.Log level: 2 info, 3 warning.
    pub level: u8,
    /// Text.
    pub message: String,
}

/// Foxglove schema names and their (minimal) JSON schemas.
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
/// Log schema name.
pub const LOG: &str = "foxglove.Log";

/// JSON Schema of the fields these messages use (Foxglove picks the
/// visualisation by schema name; the schema documents the layout).
pub fn json_schema(name: &str) -> String {
    let v = match name {
        SCENE_UPDATE => json!({
            "title": SCENE_UPDATE, "type": "object",
            "properties": {
                "deletions": {"type": "array"},
                "entities": {"type": "array", "items": {"type": "object", "properties": {
                    "timestamp": {"type": "object"}, "frame_id": {"type": "string"},
                    "id": {"type": "string"}, "lifetime": {"type": "object"},
                    "frame_locked": {"type": "boolean"}, "metadata": {"type": "array"},
                    "arrows": {"type": "array"}, "cubes": {"type": "array"},
                    "spheres": {"type": "array"}, "cylinders": {"type": "array"},
                    "lines": {"type": "array"}, "triangles": {"type": "array"},
                    "texts": {"type": "array"}, "models": {"type": "array"}}}}
            }
        }),
        _ => json!({
            "title": LOG, "type": "object",
            "properties": {
                "timestamp": {"type": "object"}, "level": {"type": "integer"},
                "message": {"type": "string"}, "name": {"type": "string"},
                "file": {"type": "string"}, "line": {"type": "integer"}
            }
        }),
    };
    v.to_string()
}

/// Nanoseconds of a time in seconds (clamped at 0).
pub fn nanos(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e9).round() as u64
}

fn stamp(t_s: f64) -> Value {
    let ns = nanos(t_s);
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn point(p: &Vector2<f64>) -> Value {
    json!({"x": p.x, "y": p.y, "z": 0.0})
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

fn pose(p: &Vector2<f64>, yaw: f64) -> Value {
    json!({"position": point(p), "orientation": {"x": 0.0, "y": 0.0, "z": (yaw / 2.0).sin(), "w": (yaw / 2.0).cos()}})
}

fn entity(t_s: f64, id: &str, spheres: Vec<Value>, lines: Vec<Value>, texts: Vec<Value>) -> Value {
    json!({
        "timestamp": stamp(t_s), "frame_id": "cell", "id": id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
        "arrows": [], "cubes": [], "spheres": spheres, "cylinders": [], "lines": lines,
        "triangles": [], "texts": texts, "models": []
    })
}

fn line(points: &[Vector2<f64>], thickness: f64, c: Value) -> Value {
    json!({
        "type": 0, "pose": pose(&Vector2::zeros(), 0.0), "thickness": thickness,
        "scale_invariant": false, "points": points.iter().map(point).collect::<Vec<_>>(),
        "color": c, "colors": [], "indices": []
    })
}

/// The 2-sigma ellipse of a covariance as (semi-axes, yaw of the first).
pub fn ellipse(cov: &Matrix2<f64>) -> (Vector2<f64>, f64) {
    let e = cov.symmetric_eigen();
    let (i, j) = if e.eigenvalues[0] >= e.eigenvalues[1] {
        (0, 1)
    } else {
        (1, 0)
    };
    let v = e.eigenvectors.column(i);
    (
        Vector2::new(
            2.0 * e.eigenvalues[i].max(0.0).sqrt(),
            2.0 * e.eigenvalues[j].max(0.0).sqrt(),
        ),
        v[1].atan2(v[0]),
    )
}

/// The scene at a frame: worker (body radius), predicted 2-sigma ellipses
/// (flattened spheres, fading with the horizon), planned end-point path,
/// the arm's links, the target and a status text.
pub fn scene_update(f: &VizFrame, body_radius_m: f64) -> Value {
    let worker = json!({"pose": pose(&f.worker, 0.0), "size": {"x": 2.0 * body_radius_m, "y": 2.0 * body_radius_m, "z": 0.02}, "color": color(0.2, 0.6, 0.2, 0.6)});
    let n = f.prediction.len().max(1) as f64;
    let ellipses: Vec<Value> = f
        .prediction
        .iter()
        .enumerate()
        .map(|(k, (m, c))| {
            let (axes, yaw) = ellipse(c);
            json!({"pose": pose(m, yaw), "size": {"x": 2.0 * axes.x, "y": 2.0 * axes.y, "z": 0.01},
                   "color": color(0.9, 0.5, 0.1, 0.45 * (1.0 - k as f64 / n) + 0.05)})
        })
        .collect();
    let arm_c = if f.safe_stop {
        color(0.85, 0.1, 0.1, 1.0)
    } else {
        color(0.15, 0.3, 0.8, 1.0)
    };
    let mut entities = vec![
        entity(f.t_s, "worker", vec![worker], vec![], vec![]),
        entity(f.t_s, "prediction", ellipses, vec![], vec![]),
        entity(
            f.t_s,
            "arm",
            vec![],
            vec![line(&f.arm, 0.05, arm_c)],
            vec![json!({
                "pose": pose(&(f.arm[0] + Vector2::new(0.0, -0.25)), 0.0), "billboard": true, "font_size": 14.0,
                "scale_invariant": true, "color": color(0.1, 0.1, 0.1, 1.0),
                "text": format!("{:.2} s  {}{}", f.t_s, f.state, if f.safe_stop { "  SAFE STOP" } else { "" })
            })],
        ),
    ];
    if !f.plan.is_empty() {
        entities.push(entity(
            f.t_s,
            "plan",
            vec![],
            vec![line(&f.plan, 0.015, color(0.1, 0.7, 0.9, 0.9))],
            vec![],
        ));
    }
    if let Some(t) = f.target {
        entities.push(entity(f.t_s, "target", vec![json!({"pose": pose(&t, 0.0), "size": {"x": 0.06, "y": 0.06, "z": 0.06}, "color": color(0.9, 0.1, 0.6, 0.9)})], vec![], vec![]));
    }
    // Entities absent from this frame (no plan, no target) are deleted.
    let mut deletions = Vec::new();
    for id in ["plan", "target"] {
        if !entities.iter().any(|e| e["id"] == id) {
            deletions.push(json!({"timestamp": stamp(f.t_s), "type": 0, "id": id}));
        }
    }
    json!({"deletions": deletions, "entities": entities})
}

/// One person in an audit replay frame.
#[derive(Debug, Clone, PartialEq)]
pub struct AuditPerson {
    /// Person id.
    pub id: String,
    /// Position, m.
    pub xy: Vector2<f64>,
    /// The protective distance S_p plus the body radius, m: the robot's
    /// tool tube entering this circle is a violation.
    pub guard_m: f64,
    /// Separation below S_p at this sample.
    pub violation: bool,
}

/// The scene of an audited recording at `t_s`: the recorded robot's links
/// (a tube of the tool radius), and each person sampled at this time as a
/// body disc with its S_p circle (red while violated).
pub fn audit_scene(
    t_s: f64,
    links: &[Vector2<f64>],
    tool_radius_m: f64,
    body_radius_m: f64,
    persons: &[AuditPerson],
) -> Value {
    let mut entities = vec![entity(
        t_s,
        "robot",
        vec![],
        vec![line(
            links,
            (2.0 * tool_radius_m).max(0.03),
            color(0.15, 0.3, 0.8, 0.9),
        )],
        vec![json!({
            "pose": pose(&(links[0] + Vector2::new(0.0, -0.25)), 0.0), "billboard": true, "font_size": 14.0,
            "scale_invariant": true, "color": color(0.1, 0.1, 0.1, 1.0), "text": format!("{t_s:.2} s")
        })],
    )];
    for p in persons {
        let (r, g) = if p.violation { (0.85, 0.1) } else { (0.2, 0.6) };
        let d = 2.0 * body_radius_m.max(0.02);
        entities.push(entity(
            t_s,
            &format!("person/{}", p.id),
            vec![
                json!({"pose": pose(&p.xy, 0.0), "size": {"x": d, "y": d, "z": 0.02}, "color": color(0.2, 0.6, 0.2, 0.7)}),
                json!({"pose": pose(&p.xy, 0.0), "size": {"x": 2.0 * p.guard_m, "y": 2.0 * p.guard_m, "z": 0.005}, "color": color(r, g, 0.1, 0.25)}),
            ],
            vec![],
            vec![json!({
                "pose": pose(&(p.xy + Vector2::new(0.0, 0.3)), 0.0), "billboard": true, "font_size": 12.0,
                "scale_invariant": true, "color": color(0.1, 0.1, 0.1, 1.0), "text": p.id
            })],
        ));
    }
    json!({"deletions": [], "entities": entities})
}

/// A foxglove.Log message.
pub fn log(e: &VizEvent) -> Value {
    json!({"timestamp": stamp(e.t_s), "level": e.level, "message": e.message, "name": "coworker", "file": "", "line": 0})
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_axes_and_yaw_by_hand() {
        // Variances 0.04 along x, 0.01 along y: 2-sigma semi-axes 0.4, 0.2, yaw 0 (or pi).
        let (a, yaw) = ellipse(&Matrix2::new(0.04, 0.0, 0.0, 0.01));
        assert!((a.x - 0.4).abs() < 1e-12 && (a.y - 0.2).abs() < 1e-12);
        assert!(yaw.sin().abs() < 1e-12);
        // Rotated by 45 degrees.
        let r = nalgebra::Rotation2::new(std::f64::consts::FRAC_PI_4).into_inner();
        let c = r * Matrix2::new(0.04, 0.0, 0.0, 0.01) * r.transpose();
        let (a, yaw) = ellipse(&c);
        assert!((a.x - 0.4).abs() < 1e-9 && (a.y - 0.2).abs() < 1e-9);
        assert!((yaw.rem_euclid(std::f64::consts::PI) - std::f64::consts::FRAC_PI_4).abs() < 1e-9);
    }

    #[test]
    fn scene_has_the_entities_and_deletes_absent_ones() {
        let f = VizFrame {
            t_s: 1.5,
            worker: Vector2::new(0.5, 0.9),
            prediction: vec![(Vector2::new(0.5, 0.9), Matrix2::identity() * 0.01); 3],
            plan: vec![],
            arm: [
                Vector2::zeros(),
                Vector2::new(0.6, 0.0),
                Vector2::new(0.6, 0.5),
            ],
            target: None,
            state: "idle",
            safe_stop: true,
        };
        let s = scene_update(&f, 0.2);
        let ids: Vec<&str> = s["entities"]
            .as_array()
            .expect("entities")
            .iter()
            .map(|e| e["id"].as_str().expect("id"))
            .collect();
        assert_eq!(ids, ["worker", "prediction", "arm"]);
        assert_eq!(s["deletions"].as_array().expect("deletions").len(), 2);
        assert_eq!(
            s["entities"][1]["spheres"]
                .as_array()
                .expect("ellipses")
                .len(),
            3
        );
        assert_eq!(
            s["entities"][0]["timestamp"],
            json!({"sec": 1, "nsec": 500_000_000})
        );
        assert!(s["entities"][2]["texts"][0]["text"]
            .as_str()
            .expect("text")
            .contains("SAFE STOP"));
        assert!(serde_json::from_str::<Value>(&json_schema(SCENE_UPDATE)).is_ok());
    }
}
