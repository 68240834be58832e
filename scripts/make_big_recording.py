#!/usr/bin/env python3
"""Writes a large ROS 2 MCAP recording for the streaming-memory check.

A session of `--minutes` (default: as long as it takes to reach `--gb`):
the worker on /worker/position (geometry_msgs/msg/PointStamped, CDR) at
33.3 Hz (the cell's 0.03 s) walking the shipped cell's cycle, and a laser scan on /scan
(sensor_msgs/msg/LaserScan, 1081 ranges, CDR) at 40 Hz, in zstd chunks of
768 KiB as rosbag2 writes them. Deterministic for a seed.

  make_big_recording.py OUT.mcap [--gb 1.0] [--seed 1]
"""

import argparse
import math
import random
import struct

from mcap.writer import CompressionType, Writer

POINT_DEF = (
    "std_msgs/Header header\ngeometry_msgs/Point point\n" + "=" * 80 + "\nMSG: std_msgs/Header\n"
    "builtin_interfaces/Time stamp\nstring frame_id\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\n"
    "int32 sec\nuint32 nanosec\n" + "=" * 80 + "\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
)
SCAN_DEF = (
    "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n"
    "float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n"
    "float32[] ranges\nfloat32[] intensities\n"
)


def header(ns: int, frame: bytes) -> bytes:
    sec, nsec = divmod(ns, 1_000_000_000)
    b = struct.pack("<iII", sec, nsec, len(frame) + 1) + frame + b"\0"
    return b


def point(ns: int, x: float, y: float) -> bytes:
    h = header(ns, b"cell")
    pad = (-len(h)) % 8  # CDR aligns doubles to 8 from the byte after the encapsulation header
    return b"\x00\x01\x00\x00" + h + b"\0" * pad + struct.pack("<ddd", x, y, 0.0)


def scan(ns: int, ranges: bytes, n: int) -> bytes:
    h = header(ns, b"laser")
    pad = (-(len(h)) % 4)
    body = h + b"\0" * pad + struct.pack("<7f", -2.35, 2.35, 0.00436, 0.0, 0.025, 0.02, 30.0)
    return b"\x00\x01\x00\x00" + body + struct.pack("<I", n) + ranges + struct.pack("<I", 0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--gb", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    target = int(a.gb * 1e9)
    positions = [(-1.4, 1.1), (0.6, 0.9), (-0.7, 0.9), (-0.3, 0.9)]
    n_rays = 1081
    with open(a.out, "wb") as f:
        w = Writer(f, chunk_size=768 * 1024, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="coworker make_big_recording.py")
        ps = w.register_schema("geometry_msgs/msg/PointStamped", "ros2msg", POINT_DEF.encode())
        ss = w.register_schema("sensor_msgs/msg/LaserScan", "ros2msg", SCAN_DEF.encode())
        pc = w.register_channel("/worker/position", "cdr", ps)
        sc = w.register_channel("/scan", "cdr", ss)
        t0 = 1_767_600_000_000_000_000
        # Worker: walk 2 s between positions, work 3 s at each, repeat.
        seg_walk, seg_work = 2.0, 3.0
        k_point = k_scan = 0
        written = 0
        while written < target:
            tp = k_point * 0.03
            ts = k_scan / 40.0
            if tp <= ts:
                cyc = tp % (4 * (seg_walk + seg_work))
                i = int(cyc // (seg_walk + seg_work))
                u = cyc - i * (seg_walk + seg_work)
                a0, a1 = positions[i], positions[(i + 1) % 4]
                s = 0.0 if u < seg_work else 0.5 - 0.5 * math.cos(math.pi * (u - seg_work) / seg_walk)
                x = a0[0] + s * (a1[0] - a0[0]) + rng.gauss(0, 0.01)
                y = a0[1] + s * (a1[1] - a0[1]) + rng.gauss(0, 0.01)
                ns = t0 + round(tp * 1e9)
                m = point(ns, x, y)
                w.add_message(pc, log_time=ns, data=m, publish_time=ns, sequence=k_point)
                k_point += 1
            else:
                ns = t0 + round(ts * 1e9)
                ranges = rng.randbytes(4 * n_rays)  # incompressible, like real range noise
                m = scan(ns, ranges, n_rays)
                w.add_message(sc, log_time=ns, data=m, publish_time=ns, sequence=k_scan)
                k_scan += 1
            written += len(m) + 40
        w.finish()
    print(f"{a.out}: {k_point} worker and {k_scan} scan messages, {k_point * 0.03 / 60:.1f} min")


if __name__ == "__main__":
    main()
