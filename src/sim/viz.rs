//! Replay frames of a closed-loop run for Foxglove, pure: what the sensor
//! saw, what the predictor predicted, what the planner planned and where the
//! arm was at each sensor step, turned into `foxglove.SceneUpdate` and
//! `foxglove.Log` messages (JSON encoding). The MCAP file is written by
//! [`crate::io::viz_mcap`].

use nalgebra::{Matrix2, Vector2};
use serde::Serialize;
use serde_json::json;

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

// The messages as typed values, serialised straight to JSON text (no tree
// of maps per message). Fields are declared in alphabetical order: the
// files have always been written with sorted keys, and stay byte-identical.

/// `foxglove.Time`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stamp {
    nsec: u64,
    sec: u64,
}

fn stamp(t_s: f64) -> Stamp {
    let ns = nanos(t_s);
    Stamp {
        nsec: ns % 1_000_000_000,
        sec: ns / 1_000_000_000,
    }
}

/// `foxglove.Vector3` / `Point3`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Vec3 {
    x: f64,
    y: f64,
    z: f64,
}

fn point(p: &Vector2<f64>) -> Vec3 {
    Vec3 {
        x: p.x,
        y: p.y,
        z: 0.0,
    }
}

/// `foxglove.Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quat {
    w: f64,
    x: f64,
    y: f64,
    z: f64,
}

/// `foxglove.Color`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Color {
    a: f64,
    b: f64,
    g: f64,
    r: f64,
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { a, b, g, r }
}

/// `foxglove.Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pose {
    orientation: Quat,
    position: Vec3,
}

fn pose(p: &Vector2<f64>, yaw: f64) -> Pose {
    Pose {
        orientation: Quat {
            w: (yaw / 2.0).cos(),
            x: 0.0,
            y: 0.0,
            z: (yaw / 2.0).sin(),
        },
        position: point(p),
    }
}

/// `foxglove.SpherePrimitive`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sphere {
    color: Color,
    pose: Pose,
    size: Vec3,
}

fn sphere(p: Pose, x: f64, y: f64, z: f64, color: Color) -> Sphere {
    Sphere {
        color,
        pose: p,
        size: Vec3 { x, y, z },
    }
}

/// An empty array field.
type None0 = [u8; 0];

/// `foxglove.LinePrimitive` (a line strip, one colour).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Line {
    color: Color,
    colors: None0,
    indices: None0,
    points: Vec<Vec3>,
    pose: Pose,
    scale_invariant: bool,
    thickness: f64,
    r#type: u8,
}

fn line(points: &[Vector2<f64>], thickness: f64, c: Color) -> Line {
    Line {
        color: c,
        colors: [],
        indices: [],
        points: points.iter().map(point).collect(),
        pose: pose(&Vector2::zeros(), 0.0),
        scale_invariant: false,
        thickness,
        r#type: 0,
    }
}

/// `foxglove.TextPrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Text {
    billboard: bool,
    color: Color,
    font_size: f64,
    pose: Pose,
    scale_invariant: bool,
    text: String,
}

fn text(at: &Vector2<f64>, font_size: f64, text: String) -> Text {
    Text {
        billboard: true,
        color: color(0.1, 0.1, 0.1, 1.0),
        font_size,
        pose: pose(at, 0.0),
        scale_invariant: true,
        text,
    }
}

/// `foxglove.SceneEntity` with the primitives these replays use.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Entity {
    arrows: None0,
    cubes: None0,
    cylinders: None0,
    frame_id: &'static str,
    frame_locked: bool,
    /// The entity's id.
    pub id: String,
    lifetime: Stamp,
    lines: Vec<Line>,
    metadata: None0,
    models: None0,
    /// Its spheres.
    pub spheres: Vec<Sphere>,
    /// Its texts.
    pub texts: Vec<Text>,
    /// Its time.
    pub timestamp: Stamp,
    triangles: None0,
}

fn entity(t_s: f64, id: &str, spheres: Vec<Sphere>, lines: Vec<Line>, texts: Vec<Text>) -> Entity {
    Entity {
        arrows: [],
        cubes: [],
        cylinders: [],
        frame_id: "cell",
        frame_locked: false,
        id: id.to_owned(),
        lifetime: Stamp { nsec: 0, sec: 0 },
        lines,
        metadata: [],
        models: [],
        spheres,
        texts,
        timestamp: stamp(t_s),
        triangles: [],
    }
}

/// `foxglove.SceneEntityDeletion` (by id).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Deletion {
    /// The deleted entity.
    pub id: &'static str,
    timestamp: Stamp,
    r#type: u8,
}

/// `foxglove.SceneUpdate`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneUpdate {
    /// Entities deleted at this time.
    pub deletions: Vec<Deletion>,
    /// Entities added or replaced.
    pub entities: Vec<Entity>,
}

/// `foxglove.Log`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Log<'a> {
    file: &'static str,
    level: u8,
    line: u32,
    message: &'a str,
    name: &'static str,
    timestamp: Stamp,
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
pub fn scene_update(f: &VizFrame, body_radius_m: f64) -> SceneUpdate {
    let d = 2.0 * body_radius_m;
    let worker = sphere(pose(&f.worker, 0.0), d, d, 0.02, color(0.2, 0.6, 0.2, 0.6));
    let n = f.prediction.len().max(1) as f64;
    let ellipses: Vec<Sphere> = f
        .prediction
        .iter()
        .enumerate()
        .map(|(k, (m, c))| {
            let (axes, yaw) = ellipse(c);
            let c = color(0.9, 0.5, 0.1, 0.45 * (1.0 - k as f64 / n) + 0.05);
            sphere(pose(m, yaw), 2.0 * axes.x, 2.0 * axes.y, 0.01, c)
        })
        .collect();
    let arm_c = if f.safe_stop {
        color(0.85, 0.1, 0.1, 1.0)
    } else {
        color(0.15, 0.3, 0.8, 1.0)
    };
    let status = format!(
        "{:.2} s  {}{}",
        f.t_s,
        f.state,
        if f.safe_stop { "  SAFE STOP" } else { "" }
    );
    let mut entities = vec![
        entity(f.t_s, "worker", vec![worker], vec![], vec![]),
        entity(f.t_s, "prediction", ellipses, vec![], vec![]),
        entity(
            f.t_s,
            "arm",
            vec![],
            vec![line(&f.arm, 0.05, arm_c)],
            vec![text(&(f.arm[0] + Vector2::new(0.0, -0.25)), 14.0, status)],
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
        let c = color(0.9, 0.1, 0.6, 0.9);
        entities.push(entity(
            f.t_s,
            "target",
            vec![sphere(pose(&t, 0.0), 0.06, 0.06, 0.06, c)],
            vec![],
            vec![],
        ));
    }
    // Entities absent from this frame (no plan, no target) are deleted.
    let mut deletions = Vec::new();
    for id in ["plan", "target"] {
        if !entities.iter().any(|e| e.id == id) {
            deletions.push(Deletion {
                id,
                timestamp: stamp(f.t_s),
                r#type: 0,
            });
        }
    }
    SceneUpdate {
        deletions,
        entities,
    }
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
) -> SceneUpdate {
    let mut entities = vec![entity(
        t_s,
        "robot",
        vec![],
        vec![line(
            links,
            (2.0 * tool_radius_m).max(0.03),
            color(0.15, 0.3, 0.8, 0.9),
        )],
        vec![text(
            &(links[0] + Vector2::new(0.0, -0.25)),
            14.0,
            format!("{t_s:.2} s"),
        )],
    )];
    for p in persons {
        let (r, g) = if p.violation { (0.85, 0.1) } else { (0.2, 0.6) };
        let d = 2.0 * body_radius_m.max(0.02);
        let guard = 2.0 * p.guard_m;
        entities.push(entity(
            t_s,
            &format!("person/{}", p.id),
            vec![
                sphere(pose(&p.xy, 0.0), d, d, 0.02, color(0.2, 0.6, 0.2, 0.7)),
                sphere(
                    pose(&p.xy, 0.0),
                    guard,
                    guard,
                    0.005,
                    color(r, g, 0.1, 0.25),
                ),
            ],
            vec![],
            vec![text(&(p.xy + Vector2::new(0.0, 0.3)), 12.0, p.id.clone())],
        ));
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// A foxglove.Log message.
pub fn log(e: &VizEvent) -> Log<'_> {
    Log {
        file: "",
        level: e.level,
        line: 0,
        message: &e.message,
        name: "coworker",
        timestamp: stamp(e.t_s),
    }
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
        let s = serde_json::to_value(scene_update(&f, 0.2)).expect("json");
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
        assert!(serde_json::from_str::<serde_json::Value>(&json_schema(SCENE_UPDATE)).is_ok());
    }
}
