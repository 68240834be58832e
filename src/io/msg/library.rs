//! Message definitions for recordings that carry only type names (rosbag2
//! sqlite3 files written by ROS 2 Humble have no `message_definitions`
//! table): the definitions coworker ships (`msgs/<pkg>/msg/<Type>.msg`, the
//! Humble layouts of the common interface packages and the tracker types
//! with a published definition), plus any directories a cell names
//! (`[sensor] msg_paths`, the same layout). [`Library::full_text`] joins a
//! type's definition with those of every type it uses into the text the
//! schema parser reads, as a recording would have carried it.

use super::schema::{normalize, used_types};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The shipped definitions: (type, text).
const SHIPPED: &[(&str, &str)] = &[
    (
        "builtin_interfaces/msg/Duration",
        include_str!("../../../msgs/builtin_interfaces/msg/Duration.msg"),
    ),
    (
        "builtin_interfaces/msg/Time",
        include_str!("../../../msgs/builtin_interfaces/msg/Time.msg"),
    ),
    (
        "geometry_msgs/msg/Point",
        include_str!("../../../msgs/geometry_msgs/msg/Point.msg"),
    ),
    (
        "geometry_msgs/msg/Point32",
        include_str!("../../../msgs/geometry_msgs/msg/Point32.msg"),
    ),
    (
        "geometry_msgs/msg/PointStamped",
        include_str!("../../../msgs/geometry_msgs/msg/PointStamped.msg"),
    ),
    (
        "geometry_msgs/msg/Pose",
        include_str!("../../../msgs/geometry_msgs/msg/Pose.msg"),
    ),
    (
        "geometry_msgs/msg/PoseArray",
        include_str!("../../../msgs/geometry_msgs/msg/PoseArray.msg"),
    ),
    (
        "geometry_msgs/msg/PoseStamped",
        include_str!("../../../msgs/geometry_msgs/msg/PoseStamped.msg"),
    ),
    (
        "geometry_msgs/msg/PoseWithCovariance",
        include_str!("../../../msgs/geometry_msgs/msg/PoseWithCovariance.msg"),
    ),
    (
        "geometry_msgs/msg/PoseWithCovarianceStamped",
        include_str!("../../../msgs/geometry_msgs/msg/PoseWithCovarianceStamped.msg"),
    ),
    (
        "geometry_msgs/msg/Quaternion",
        include_str!("../../../msgs/geometry_msgs/msg/Quaternion.msg"),
    ),
    (
        "geometry_msgs/msg/Transform",
        include_str!("../../../msgs/geometry_msgs/msg/Transform.msg"),
    ),
    (
        "geometry_msgs/msg/TransformStamped",
        include_str!("../../../msgs/geometry_msgs/msg/TransformStamped.msg"),
    ),
    (
        "geometry_msgs/msg/Twist",
        include_str!("../../../msgs/geometry_msgs/msg/Twist.msg"),
    ),
    (
        "geometry_msgs/msg/TwistStamped",
        include_str!("../../../msgs/geometry_msgs/msg/TwistStamped.msg"),
    ),
    (
        "geometry_msgs/msg/TwistWithCovariance",
        include_str!("../../../msgs/geometry_msgs/msg/TwistWithCovariance.msg"),
    ),
    (
        "geometry_msgs/msg/Vector3",
        include_str!("../../../msgs/geometry_msgs/msg/Vector3.msg"),
    ),
    (
        "geometry_msgs/msg/Vector3Stamped",
        include_str!("../../../msgs/geometry_msgs/msg/Vector3Stamped.msg"),
    ),
    (
        "hri_msgs/msg/IdsList",
        include_str!("../../../msgs/hri_msgs/msg/IdsList.msg"),
    ),
    (
        "people_msgs/msg/People",
        include_str!("../../../msgs/people_msgs/msg/People.msg"),
    ),
    (
        "people_msgs/msg/Person",
        include_str!("../../../msgs/people_msgs/msg/Person.msg"),
    ),
    (
        "sensor_msgs/msg/CompressedImage",
        include_str!("../../../msgs/sensor_msgs/msg/CompressedImage.msg"),
    ),
    (
        "sensor_msgs/msg/JointState",
        include_str!("../../../msgs/sensor_msgs/msg/JointState.msg"),
    ),
    (
        "std_msgs/msg/ColorRGBA",
        include_str!("../../../msgs/std_msgs/msg/ColorRGBA.msg"),
    ),
    (
        "std_msgs/msg/Float64",
        include_str!("../../../msgs/std_msgs/msg/Float64.msg"),
    ),
    (
        "std_msgs/msg/Header",
        include_str!("../../../msgs/std_msgs/msg/Header.msg"),
    ),
    (
        "std_msgs/msg/Int32",
        include_str!("../../../msgs/std_msgs/msg/Int32.msg"),
    ),
    (
        "std_msgs/msg/String",
        include_str!("../../../msgs/std_msgs/msg/String.msg"),
    ),
    (
        "tf2_msgs/msg/TFMessage",
        include_str!("../../../msgs/tf2_msgs/msg/TFMessage.msg"),
    ),
    (
        "visualization_msgs/msg/Marker",
        include_str!("../../../msgs/visualization_msgs/msg/Marker.msg"),
    ),
    (
        "visualization_msgs/msg/MarkerArray",
        include_str!("../../../msgs/visualization_msgs/msg/MarkerArray.msg"),
    ),
    (
        "visualization_msgs/msg/MeshFile",
        include_str!("../../../msgs/visualization_msgs/msg/MeshFile.msg"),
    ),
    (
        "visualization_msgs/msg/UVCoordinate",
        include_str!("../../../msgs/visualization_msgs/msg/UVCoordinate.msg"),
    ),
];

/// Message definitions by type name (kept as `pkg/Type`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Library {
    defs: BTreeMap<String, String>,
}

impl Default for Library {
    fn default() -> Self {
        Self::shipped()
    }
}

impl Library {
    /// The definitions coworker ships.
    pub fn shipped() -> Self {
        Self {
            defs: SHIPPED
                .iter()
                .map(|(n, t)| (normalize(n), t.to_string()))
                .collect(),
        }
    }

    /// The shipped definitions and every `<pkg>/msg/<Type>.msg` under the
    /// directories `dirs` (these win over shipped ones of the same name).
    pub fn with_dirs(dirs: &[PathBuf]) -> Result<Self, (PathBuf, std::io::Error)> {
        let mut lib = Self::shipped();
        for d in dirs {
            let pkgs = std::fs::read_dir(d).map_err(|e| (d.clone(), e))?;
            let mut found = Vec::new();
            for p in pkgs.flatten() {
                let msg = p.path().join("msg");
                let Ok(files) = std::fs::read_dir(&msg) else {
                    continue;
                };
                for f in files.flatten() {
                    let f = f.path();
                    if f.extension().is_some_and(|e| e == "msg") {
                        found.push(f);
                    }
                }
            }
            found.sort();
            for f in found {
                lib.add_file(&f).map_err(|e| (f.clone(), e))?;
            }
        }
        Ok(lib)
    }

    fn add_file(&mut self, f: &Path) -> std::io::Result<()> {
        let text = std::fs::read_to_string(f)?;
        let ty = f.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        let pkg = f
            .parent()
            .and_then(Path::parent)
            .and_then(|p| p.file_name())
            .and_then(|s| s.to_str())
            .unwrap_or("");
        self.defs.insert(format!("{pkg}/{ty}"), text);
        Ok(())
    }

    /// How many definitions it holds.
    pub fn len(&self) -> usize {
        self.defs.len()
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.defs.is_empty()
    }

    /// The full definition text of `type_name` (its fields, then every type
    /// it uses after a `=` line and `MSG: pkg/Type`); None when the type is
    /// unknown. A used type the library lacks is left out: the schema
    /// parser then names it.
    pub fn full_text(&self, type_name: &str) -> Option<String> {
        let root = normalize(type_name.trim());
        let mut out = self.defs.get(&root)?.clone();
        let mut done = vec![root.clone()];
        let mut todo = vec![root];
        while let Some(t) = todo.pop() {
            let Some(text) = self.defs.get(&t) else {
                continue;
            };
            let pkg = t.split('/').next().unwrap_or("");
            for u in used_types(text) {
                let full = if u == "Header" {
                    "std_msgs/Header".to_string()
                } else if u.contains('/') {
                    normalize(&u)
                } else {
                    format!("{pkg}/{u}")
                };
                if done.contains(&full) {
                    continue;
                }
                done.push(full.clone());
                if let Some(d) = self.defs.get(&full) {
                    out.push_str(&format!("\n{}\nMSG: {full}\n{d}", "=".repeat(80)));
                    todo.push(full);
                }
            }
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::msg::schema::Schema;

    #[test]
    fn every_shipped_type_parses_with_its_dependencies() {
        let lib = Library::shipped();
        assert_eq!(lib.len(), SHIPPED.len());
        for (name, _) in SHIPPED {
            let text = lib.full_text(name).expect("known");
            Schema::parse(name, &text).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        let t = lib
            .full_text("visualization_msgs/MarkerArray")
            .expect("marker array");
        let s = Schema::parse("visualization_msgs/msg/MarkerArray", &t).expect("parses");
        // MarkerArray, Marker, Header, Time, Pose, Point, Quaternion, Vector3,
        // ColorRGBA, Duration, CompressedImage, UVCoordinate, MeshFile.
        assert_eq!(s.types.len(), 13, "{t}");
        assert!(lib.full_text("nobody_msgs/msg/Nothing").is_none());
    }

    #[test]
    fn a_directory_adds_and_overrides_definitions() {
        let d = std::env::temp_dir().join(format!("coworker-msgs-{}", std::process::id()));
        std::fs::create_dir_all(d.join("acme_msgs/msg")).expect("dir");
        std::fs::write(d.join("acme_msgs/msg/Worker.msg"), "Header header\nPos p\n").expect("w");
        std::fs::write(d.join("acme_msgs/msg/Pos.msg"), "float32 x\nfloat32 y\n").expect("w");
        let lib = Library::with_dirs(std::slice::from_ref(&d)).expect("reads");
        assert_eq!(lib.len(), SHIPPED.len() + 2);
        let t = lib.full_text("acme_msgs/Worker").expect("known");
        let s = Schema::parse("acme_msgs/msg/Worker", &t).expect("parses");
        assert!(s.types.iter().any(|m| m.name == "acme_msgs/Pos"), "{t}");
        assert!(Library::with_dirs(&[d.join("missing")]).is_err());
        std::fs::remove_dir_all(&d).ok();
    }
}
