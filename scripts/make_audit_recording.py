#!/usr/bin/env python3
"""Write a long recording for the audit benchmark with Python rosbags: a
worker (PointStamped on /worker/position, 33 Hz) walking back and forth in
front of an arm whose joints (JointState on /arm/joint_states, 125 Hz,
names shoulder and elbow, positions and velocities) swing smoothly; rosbag2
with MCAP storage.

    .venv/bin/python scripts/make_audit_recording.py --minutes 60 --out /tmp/audit-hour
"""

from __future__ import annotations

import argparse
import math
import shutil
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_typestore

T0 = 1_767_603_600_000_000_000


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    if a.out.exists():
        shutil.rmtree(a.out)
    s = get_typestore(Stores.ROS2_HUMBLE)
    T = s.types
    dur_ns = int(a.minutes * 60e9)

    def header(t):
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9), frame_id="cell")

    events = []
    for k in range(dur_ns // 30_303_030):
        t = T0 + k * 30_303_030
        ts = (t - T0) * 1e-9
        x = -0.8 + 1.6 * (0.5 + 0.5 * math.sin(ts * 0.4))
        y = 1.0 + 0.3 * math.sin(ts * 1.1)
        m = T["geometry_msgs/msg/PointStamped"](header=header(t), point=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0))
        events.append((t, 0, s.serialize_cdr(m, "geometry_msgs/msg/PointStamped")))
    for k in range(dur_ns // 8_000_000):
        t = T0 + k * 8_000_000
        ts = (t - T0) * 1e-9
        q = [1.2 + 0.8 * math.sin(ts * 0.5), 0.9 + 0.5 * math.sin(ts * 0.7)]
        qd = [0.4 * math.cos(ts * 0.5), 0.35 * math.cos(ts * 0.7)]
        m = T["sensor_msgs/msg/JointState"](header=header(t), name=["shoulder", "elbow"],
                                             position=np.array(q), velocity=np.array(qd),
                                             effort=np.array([], dtype=np.float64))
        events.append((t, 1, s.serialize_cdr(m, "sensor_msgs/msg/JointState")))
    events.sort(key=lambda e: (e[0], e[1]))
    with Writer(a.out, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c = [w.add_connection("/worker/position", "geometry_msgs/msg/PointStamped", typestore=s),
             w.add_connection("/arm/joint_states", "sensor_msgs/msg/JointState", typestore=s)]
        for t, i, data in events:
            w.write(c[i], t, data)
    n = sum(1 for e in events if e[1] == 0)
    print(f"{a.out}: {n} worker and {len(events) - n} joint messages, {a.minutes} min")


if __name__ == "__main__":
    main()
