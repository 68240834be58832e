#!/usr/bin/env python3
"""Dynamic decoding of body-tracking MarkerArrays: Python rosbags against coworker.

Usage:
    .venv/bin/python scripts/bench_markers.py --coworker target/release/coworker \
        [--messages 5000] [--markers 32] [--repeat 3] [--dir /tmp/coworker_markers]

Writes a rosbag2 directory (MCAP storage, uncompressed) with --messages
`visualization_msgs/msg/MarkerArray` messages of --markers markers each
(one body, ids 100..100+markers-1, a SPHERE per joint) on /body/markers
with Python rosbags, then times, best of --repeat (time.perf_counter):

* rosbags: AnyReader over the bag, deserialize every message (CDR, from the
  bag's own schema text), touch every marker's id and pose.position;
* coworker: the whole process `coworker export BAG --path
  /body/markers.markers[:].pose.position --person-id .id --out TMP --force`
  (decode from the bag's schema text, every marker's id and position,
  written as CSV and Parquet) - the slower of the two things coworker could
  be timed on, since it also writes the files.

Prints one line per tool (N msgs in T s = R msg/s) and a JSON line with both
and the ratio.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore


def write_bag(d: Path, n: int, markers: int) -> None:
    if d.exists():
        shutil.rmtree(d)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    M = ts.types["visualization_msgs/msg/Marker"]
    MA = ts.types["visualization_msgs/msg/MarkerArray"]
    H = ts.types["std_msgs/msg/Header"]
    T = ts.types["builtin_interfaces/msg/Time"]
    D = ts.types["builtin_interfaces/msg/Duration"]
    P = ts.types["geometry_msgs/msg/Pose"]
    Pt = ts.types["geometry_msgs/msg/Point"]
    Q = ts.types["geometry_msgs/msg/Quaternion"]
    V = ts.types["geometry_msgs/msg/Vector3"]
    C = ts.types["std_msgs/msg/ColorRGBA"]
    CI = ts.types["sensor_msgs/msg/CompressedImage"]
    MF = ts.types["visualization_msgs/msg/MeshFile"]
    import numpy as np

    t0 = 1_700_000_000_000_000_000
    with Writer(d, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/body/markers", MA.__msgtype__, typestore=ts)
        for i in range(n):
            ns = t0 + i * 33_333_333
            stamp = T(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            ms = []
            for j in range(markers):
                ms.append(
                    M(
                        header=H(stamp=stamp, frame_id="cell"),
                        ns="body",
                        id=100 + j,
                        type=2,
                        action=0,
                        pose=P(
                            position=Pt(x=0.02 * i + 0.01 * j, y=0.5 * math.sin(0.1 * i) + 0.005 * j, z=0.03 * j),
                            orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
                        ),
                        scale=V(x=0.05, y=0.05, z=0.05),
                        color=C(r=1.0, g=0.5, b=0.0, a=1.0),
                        lifetime=D(sec=0, nanosec=0),
                        frame_locked=False,
                        points=[],
                        colors=[],
                        texture_resource="",
                        texture=CI(header=H(stamp=T(sec=0, nanosec=0), frame_id=""), format="", data=np.zeros(0, dtype=np.uint8)),
                        uv_coordinates=[],
                        text="",
                        mesh_resource="",
                        mesh_file=MF(filename="", data=np.zeros(0, dtype=np.uint8)),
                        mesh_use_embedded_materials=False,
                    )
                )
            w.write(conn, ns, ts.serialize_cdr(MA(markers=ms), MA.__msgtype__))


def time_rosbags(d: Path) -> tuple[int, float]:
    t = time.perf_counter()
    n = 0
    with AnyReader([d]) as r:
        for conn, _, raw in r.messages():
            m = r.deserialize(raw, conn.msgtype)
            for mk in m.markers:
                _ = (mk.id, mk.pose.position.x, mk.pose.position.y, mk.pose.position.z)
            n += 1
    return n, time.perf_counter() - t


def time_coworker(exe: str, d: Path, out: Path) -> float:
    t = time.perf_counter()
    subprocess.run(
        [exe, "export", str(d), "--path", "/body/markers.markers[:].pose.position", "--person-id", ".id",
         "--out", str(out), "--force"],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--coworker", required=True)
    ap.add_argument("--messages", type=int, default=5000)
    ap.add_argument("--markers", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dir", default="/tmp/coworker_markers")
    a = ap.parse_args()
    d = Path(a.dir)
    write_bag(d, a.messages, a.markers)
    out = Path(tempfile.mkdtemp())
    rb = [time_rosbags(d) for _ in range(a.repeat)]
    n = rb[0][0]
    rb_best = min(t for _, t in rb)
    cw = [time_coworker(a.coworker, d, out) for _ in range(a.repeat)]
    cw_best = min(cw)
    print(f"rosbags {version('rosbags')}: {n} msgs in {rb_best:.3f} s = {n / rb_best:.0f} msg/s")
    print(f"coworker export: {n} msgs in {cw_best:.3f} s = {n / cw_best:.0f} msg/s")
    print(json.dumps({"messages": n, "markers": a.markers, "rosbags_s": [t for _, t in rb], "coworker_s": cw,
                      "ratio": rb_best / cw_best}))
    shutil.rmtree(out)


if __name__ == "__main__":
    main()
