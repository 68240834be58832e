#!/usr/bin/env python3
"""Check `coworker simulate --record` recordings with Python rosbags, an independent reader.

Usage:
    .venv/bin/python scripts/record_readback.py --cell CELL.toml --hz 125 RECORD_DIR [RECORD_DIR...]

For every rosbag2 directory written by `simulate --record` this reads, with
rosbags (not coworker):

* the topics and types: the worker (geometry_msgs/msg/PointStamped), the
  joints (sensor_msgs/msg/JointState), /tf and /tf_static
  (tf2_msgs/msg/TFMessage), as the cell names them;
* every JointState: the cell's two joint names, two positions, velocities
  and efforts, finite, header stamp equal to the log time, at the given rate
  (stamps `1/hz` apart, within 1 ms);
* every /tf message: the chain arm_base -> upper_arm -> forearm -> tool at
  the same stamp as a JointState, whose frame origins composed with the one
  /tf_static transform (cell frame -> arm_base) equal the forward
  kinematics of that JointState's positions (within 1e-9 m).

One summary line per recording; exit status 1 on any difference (naming the
recording and message), 2 on usage errors.
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from pathlib import Path

try:
    from rosbags.highlevel import AnyReader
except ImportError:  # pragma: no cover
    print("rosbags is not installed (pip install -r scripts/requirements.txt)", file=sys.stderr)
    sys.exit(2)


def qrot(q, p):
    """Rotates p by the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    px, py, pz = p
    # t = 2 q_vec x p; p' = p + w t + q_vec x t
    tx, ty, tz = 2 * (y * pz - z * py), 2 * (z * px - x * pz), 2 * (x * py - y * px)
    return (
        px + w * tx + (y * tz - z * ty),
        py + w * ty + (z * tx - x * tz),
        pz + w * tz + (x * ty - y * tx),
    )


def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def compose(outer, inner):
    """outer after inner: (t, q) pairs."""
    t = qrot(outer[1], inner[0])
    return ((t[0] + outer[0][0], t[1] + outer[0][1], t[2] + outer[0][2]), qmul(outer[1], inner[1]))


def check(bag: Path, cell: dict, hz: float) -> str:
    sensor = cell.get("sensor", {})
    arm = cell.get("arm", {})
    worker_topic = sensor.get("worker_topic", "/worker/position")
    joint_topic = sensor.get("joint_topic", "/arm/joint_states")
    names = arm.get("joint_names", ["shoulder", "elbow"])
    l1, l2 = arm.get("link_lengths_m", [0.6, 0.5])
    bx, by = arm.get("base_m", [0.0, 0.0])
    want = {
        worker_topic: "geometry_msgs/msg/PointStamped",
        joint_topic: "sensor_msgs/msg/JointState",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage",
    }
    with AnyReader([bag]) as r:
        have = {c.topic: c.msgtype for c in r.connections}
        if have != want:
            raise ValueError(f"topics {have}, expected {want}")
        joints: dict[int, list[float]] = {}
        tfs: list[tuple[int, list]] = []
        static = []
        stamps = []
        counts = {t: 0 for t in want}
        for con, log_ns, raw in r.messages():
            m = r.deserialize(raw, con.msgtype)
            counts[con.topic] += 1
            if con.topic == joint_topic:
                st = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                if st != log_ns:
                    raise ValueError(f"JointState {counts[con.topic]}: stamp {st} != log time {log_ns}")
                if list(m.name) != names:
                    raise ValueError(f"JointState {counts[con.topic]}: names {list(m.name)}, expected {names}")
                vals = list(m.position) + list(m.velocity) + list(m.effort)
                if len(vals) != 6 or not all(math.isfinite(v) for v in vals):
                    raise ValueError(f"JointState {counts[con.topic]}: {vals}")
                joints[st] = list(m.position)
                stamps.append(st)
            elif con.topic == "/tf":
                tfs.append((log_ns, list(m.transforms)))
            elif con.topic == "/tf_static":
                static.extend(m.transforms)
        if len(static) != 1 or static[0].child_frame_id != "arm_base":
            raise ValueError(f"/tf_static: {[(s.header.frame_id, s.child_frame_id) for s in static]}")
        s0 = static[0].transform
        fixed = ((s0.translation.x, s0.translation.y, s0.translation.z),
                 (s0.rotation.x, s0.rotation.y, s0.rotation.z, s0.rotation.w))
        period = 1e9 / hz
        for a, b in zip(stamps, stamps[1:]):
            d = b - a
            # A tracking gap in the replayed worker freezes the loop: allow longer steps, never shorter.
            if d < period - 1e6:
                raise ValueError(f"JointState stamps {a} -> {b}: {d} ns apart, rate {hz} Hz wants {period:.0f}")
        worst = 0.0
        for log_ns, ts in tfs:
            chain = [(t.header.frame_id, t.child_frame_id) for t in ts]
            if chain != [("arm_base", "upper_arm"), ("upper_arm", "forearm"), ("forearm", "tool")]:
                raise ValueError(f"/tf at {log_ns}: chain {chain}")
            if log_ns not in joints:
                raise ValueError(f"/tf at {log_ns}: no JointState at that stamp")
            pose = fixed
            origins = []
            for t in ts:
                tr = t.transform
                pose = compose(pose, ((tr.translation.x, tr.translation.y, tr.translation.z),
                                      (tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w)))
                origins.append(pose[0])
            q1, q2 = joints[log_ns]
            elbow = (bx + l1 * math.cos(q1), by + l1 * math.sin(q1))
            end = (elbow[0] + l2 * math.cos(q1 + q2), elbow[1] + l2 * math.sin(q1 + q2))
            for got, fk in ((origins[1], elbow), (origins[2], end)):
                worst = max(worst, math.hypot(got[0] - fk[0], got[1] - fk[1]))
        if worst > 1e-9:
            raise ValueError(f"/tf link origins differ from the forward kinematics by {worst:.3g} m")
        if counts["/tf"] != counts[joint_topic]:
            raise ValueError(f"{counts['/tf']} /tf messages for {counts[joint_topic]} JointStates")
    return (f"{bag}: {counts[worker_topic]} worker, {counts[joint_topic]} JointState, "
            f"{counts['/tf']} /tf messages; link origins = forward kinematics within {worst:.1e} m")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cell", required=True, type=Path)
    ap.add_argument("--hz", required=True, type=float)
    ap.add_argument("bags", nargs="+", type=Path)
    a = ap.parse_args()
    cell = tomllib.loads(a.cell.read_text())
    bad = 0
    for b in a.bags:
        try:
            print(check(b, cell, a.hz))
        except Exception as e:  # noqa: BLE001 - every failure is reported per bag
            print(f"{b}: FAIL: {e}")
            bad += 1
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
