#!/usr/bin/env python3
"""Time reading + deserializing PointStamped messages with independent tools.

Usage:
    .venv/bin/python scripts/bench_rosbags.py BAG_DIR [--topic /worker/position] [--repeat 3]

BAG_DIR is a rosbag2 directory (MCAP storage); a bare .mcap file works too.

For rosbags the timed work is: open the bag (AnyReader; this includes zstd
file decompression for compression_mode file), read every message of the
topic, deserialize it (CDR) and touch header.stamp and point.x/y/z. The best
wall time (time.perf_counter) of --repeat runs is reported (the JSON line
also has every run's time, and for rosbags the part of each run spent
opening the bag as open_s):

    rosbags: N msgs in T s = R msg/s
    {"tool": "rosbags", ...}

If the bag's MCAP file is readable by mcap_ros2.reader (plain .mcap, i.e. not
compression_mode file and not compression_mode message), the same is timed
with mcap_ros2.reader.read_ros2_messages as a second pair of lines; otherwise
a `mcap_ros2: skipped (...)` line says why.

Needs the packages of scripts/requirements.txt.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from importlib.metadata import version
from pathlib import Path

try:
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    from ruamel.yaml import YAML
except ImportError:  # pragma: no cover - setup problem
    print(
        "bench_rosbags.py: install scripts/requirements.txt into .venv and use .venv/bin/python",
        file=sys.stderr,
    )
    sys.exit(2)

MSGTYPE = "geometry_msgs/msg/PointStamped"


TYPESTORE = None
OPEN_TIMES: list[float] = []


def run_rosbags(bag: Path, topic: str) -> tuple[int, float]:
    """One timed pass with rosbags; returns (count, seconds).

    The typestore is built once outside the timed region; opening the bag
    (metadata, summary, type registration from the bag's msgdefs, file
    decompression) is inside it and also recorded separately in OPEN_TIMES.
    """
    global TYPESTORE
    if TYPESTORE is None:
        TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    t0 = time.perf_counter()
    count = 0
    acc = 0.0
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        OPEN_TIMES.append(time.perf_counter() - t0)
        conns = [c for c in reader.connections if c.topic == topic]
        for conn in conns:
            if conn.msgtype != MSGTYPE:
                raise SystemExit(f"topic {topic} has type {conn.msgtype}, not {MSGTYPE}")
        if conns:
            for conn, _log_ns, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                p = msg.point
                acc += msg.header.stamp.nanosec + p.x + p.y + p.z
                count += 1
    elapsed = time.perf_counter() - t0
    _ = acc
    return count, elapsed


def mcap_for_mcap_ros2(bag: Path) -> tuple[Path | None, str]:
    """The MCAP file mcap_ros2 can read for this bag, or None and a reason."""
    if bag.is_file():
        if bag.suffix == ".mcap":
            return bag, ""
        return None, f"{bag.name} is not a .mcap file"
    meta_path = bag / "metadata.yaml"
    if not meta_path.exists():
        return None, "no metadata.yaml"
    meta = YAML(typ="safe").load(meta_path.read_text())["rosbag2_bagfile_information"]
    if meta.get("storage_identifier") != "mcap":
        return None, f"storage_identifier is {meta.get('storage_identifier')!r}"
    mode = (meta.get("compression_mode") or "").lower()
    if mode == "file":
        return None, "compression_mode file (the .mcap is zstd-compressed as a whole)"
    if mode == "message":
        return None, "compression_mode message (each payload is a zstd frame, not CDR)"
    files = meta.get("relative_file_paths") or []
    if len(files) != 1:
        return None, f"{len(files)} storage files (only single-file bags are timed)"
    path = bag / files[0]
    if path.suffix != ".mcap" or not path.exists():
        return None, f"{files[0]} is not an existing .mcap file"
    return path, ""


def run_mcap_ros2(path: Path, topic: str) -> tuple[int, float]:
    """One timed pass with mcap_ros2 (decoding is eager); returns (count, seconds)."""
    t0 = time.perf_counter()
    count = 0
    acc = 0.0
    for m in read_ros2_messages(str(path), topics=[topic]):
        msg = m.ros_msg
        p = msg.point
        acc += msg.header.stamp.nanosec + p.x + p.y + p.z
        count += 1
    elapsed = time.perf_counter() - t0
    _ = acc
    return count, elapsed


def best_of(fn, repeat: int) -> tuple[int, float, list[float]]:
    times = []
    counts = set()
    for _ in range(repeat):
        n, t = fn()
        counts.add(n)
        times.append(t)
    if len(counts) != 1:
        raise SystemExit(f"message count changed between runs: {sorted(counts)}")
    return counts.pop(), min(times), times


def report(tool: str, pkg: str, bag: Path, topic: str, n: int, best: float,
           times: list[float], source: Path | None = None,
           extra: dict | None = None) -> None:
    rate = n / best if best > 0 else float("inf")
    print(f"{tool}: {n} msgs in {best:.6f} s = {rate:.0f} msg/s")
    rec = {
        "tool": tool,
        "version": version(pkg),
        "bag": str(bag),
        "topic": topic,
        "msgs": n,
        "best_s": best,
        "msgs_per_s": rate,
        "repeat": len(times),
        "times_s": times,
    }
    if source is not None:
        rec["file"] = str(source)
    if extra:
        rec.update(extra)
    print(json.dumps(rec))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", metavar="BAG_DIR", type=Path)
    ap.add_argument("--topic", default="/worker/position")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")
    if not args.bag.exists():
        ap.error(f"{args.bag} does not exist")

    n, best, times = best_of(lambda: run_rosbags(args.bag, args.topic), args.repeat)
    report("rosbags", "rosbags", args.bag, args.topic, n, best, times,
           extra={"open_s": OPEN_TIMES})

    path, reason = mcap_for_mcap_ros2(args.bag)
    if path is None:
        print(f"mcap_ros2: skipped ({reason})")
        return 0
    try:
        n2, best2, times2 = best_of(lambda: run_mcap_ros2(path, args.topic), args.repeat)
    except Exception as exc:  # optional second line: never fail the rosbags result
        print(f"mcap_ros2: skipped ({type(exc).__name__}: {exc})")
        return 0
    report("mcap_ros2", "mcap-ros2-support", args.bag, args.topic, n2, best2, times2, path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
