#!/usr/bin/env python3
"""Write an N-message PointStamped recording (a worker at 33 Hz on
/worker/position) with Python rosbags in the two other containers coworker
reads: a rosbag2 directory with sqlite3 storage and a ROS 1 bag (lz4
chunks, rosbags' default chunk size), for the reader benchmarks.

    .venv/bin/python scripts/make_big_formats.py --messages 1000000 --out /tmp/big
    -> /tmp/big/db3/ (rosbag2, sqlite3) and /tmp/big/big.bag
"""

from __future__ import annotations

import argparse
import math
import shutil
from pathlib import Path

from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_typestore

T0 = 1_767_603_600_000_000_000
PERIOD = 30_303_030  # 33 Hz


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--messages", type=int, default=1_000_000)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    if a.out.exists():
        shutil.rmtree(a.out)
    a.out.mkdir(parents=True)
    s2 = get_typestore(Stores.ROS2_HUMBLE)
    s1 = get_typestore(Stores.ROS1_NOETIC)
    mt = "geometry_msgs/msg/PointStamped"

    def msg(store, i, ros1):
        t = T0 + i * PERIOD
        T = store.types
        stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
        kw = {"seq": i} if ros1 else {}
        h = T["std_msgs/msg/Header"](stamp=stamp, frame_id="cell", **kw)
        x = 1.0 + 0.8 * math.sin(i * 0.01)
        y = 0.5 * math.cos(i * 0.013)
        return T[mt](header=h, point=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0))

    w = Bag2Writer(a.out / "db3", version=8, storage_plugin=StoragePlugin.SQLITE3)
    with w:
        c = w.add_connection("/worker/position", mt, typestore=s2)
        for i in range(a.messages):
            w.write(c, T0 + i * PERIOD, s2.serialize_cdr(msg(s2, i, False), mt))
    b = Bag1Writer(a.out / "big.bag")
    b.set_compression(Bag1Writer.CompressionFormat.LZ4)
    with b:
        c = b.add_connection("/worker/position", mt, typestore=s1)
        for i in range(a.messages):
            b.write(c, T0 + i * PERIOD, s1.serialize_ros1(msg(s1, i, True), mt))
    for p in sorted(a.out.rglob("*")):
        if p.is_file():
            print(f"{p}: {p.stat().st_size} bytes")


if __name__ == "__main__":
    main()
