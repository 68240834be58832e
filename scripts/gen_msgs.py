#!/usr/bin/env python3
"""Regenerate msgs/: the ROS 2 Humble message definitions coworker ships for
recordings that carry only type names (rosbag2 sqlite3 files from Humble).

The standard interface packages' field lists are taken from rosbags'
ROS2_HUMBLE type store (the definitions as Humble's packages install them,
comments dropped; the packages are Apache-2.0 / BSD licensed); the two
tracker packages that are not in it (people_msgs, hri_msgs) are written out
below from their published .msg files. One file per type, as a ROS
interface package lays them out: msgs/<pkg>/msg/<Type>.msg.

    .venv/bin/python scripts/gen_msgs.py
"""

from pathlib import Path

from rosbags.typesys import Stores, get_typestore

OUT = Path(__file__).resolve().parent.parent / "msgs"

STANDARD = [
    "builtin_interfaces/msg/Time",
    "builtin_interfaces/msg/Duration",
    "std_msgs/msg/Header",
    "std_msgs/msg/ColorRGBA",
    "std_msgs/msg/String",
    "std_msgs/msg/Float64",
    "std_msgs/msg/Int32",
    "geometry_msgs/msg/Point",
    "geometry_msgs/msg/Point32",
    "geometry_msgs/msg/PointStamped",
    "geometry_msgs/msg/Pose",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseArray",
    "geometry_msgs/msg/PoseWithCovariance",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/Quaternion",
    "geometry_msgs/msg/Transform",
    "geometry_msgs/msg/TransformStamped",
    "geometry_msgs/msg/Twist",
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/TwistWithCovariance",
    "geometry_msgs/msg/Vector3",
    "geometry_msgs/msg/Vector3Stamped",
    "sensor_msgs/msg/JointState",
    "sensor_msgs/msg/CompressedImage",
    "visualization_msgs/msg/Marker",
    "visualization_msgs/msg/MarkerArray",
    "visualization_msgs/msg/UVCoordinate",
    "visualization_msgs/msg/MeshFile",
    "tf2_msgs/msg/TFMessage",
]

TRACKERS = {
    # wg-perception/people (ROS 2 branch)
    "people_msgs/msg/Person": (
        "string name\n"
        "geometry_msgs/Point position\n"
        "geometry_msgs/Point velocity\n"
        "float64 reliability\n"
        "string[] tagnames\n"
        "string[] tags\n"
    ),
    "people_msgs/msg/People": "std_msgs/Header header\npeople_msgs/Person[] people\n",
    # ros4hri/hri_msgs
    "hri_msgs/msg/IdsList": "std_msgs/Header header\nstring[] ids\n",
}

SEP = "=" * 80


def sections(store, name):
    """(type, own text) of name and every type it uses."""
    text, _ = store.generate_msgdef(name, ros_version=2)
    parts = text.split(SEP + "\n")
    out = [(name, parts[0])]
    for p in parts[1:]:
        head, _, body = p.partition("\n")
        pkg, ty = head.removeprefix("MSG: ").strip().split("/")
        out.append((f"{pkg}/msg/{ty}", body))
    return out


def main():
    store = get_typestore(Stores.ROS2_HUMBLE)
    defs = {}
    for name in STANDARD:
        for n, body in sections(store, name):
            defs.setdefault(n, body)
    defs.update(TRACKERS)
    for n, body in sorted(defs.items()):
        pkg, _, ty = n.split("/")
        p = OUT / pkg / "msg" / f"{ty}.msg"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(body.rstrip("\n") + "\n")
    print(f"{len(defs)} definitions in {OUT}")


if __name__ == "__main__":
    main()
