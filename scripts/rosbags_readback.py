#!/usr/bin/env python3
"""Check `coworker inspect --samples` against rosbags, an independent reader.

Usage:
    .venv/bin/python scripts/rosbags_readback.py --coworker PATH_TO_BINARY BAG_DIR [BAG_DIR...]

For every rosbag2 directory (MCAP storage, CDR messages) this reads topic
/worker/position (geometry_msgs/msg/PointStamped) with rosbags, runs

    PATH_TO_BINARY inspect --samples BAG_DIR

which must print CSV on stdout with the header

    log_time_ns,stamp_ns,x,y,z

(one row per PointStamped message of the worker topic, in log-time order,
floats in shortest round-trip form), and compares the two:

* same number of messages,
* identical log times (integers),
* stamp_ns == header.stamp.sec * 1_000_000_000 + header.stamp.nanosec (integers),
* x, y, z exactly equal as IEEE-754 doubles (bit for bit; NaN equals NaN).

One summary line is printed per bag. Exit status 1 if any bag differs (the
message names the bag and the first differing message index), 2 on usage
errors or a missing rosbags, 0 when everything matches.

Needs the packages of scripts/requirements.txt (rosbags).
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

try:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
except ImportError:  # pragma: no cover - setup problem
    print(
        "rosbags_readback.py: rosbags is not installed; run\n"
        "  python3 -m venv .venv && .venv/bin/pip install -r scripts/requirements.txt\n"
        "and use .venv/bin/python",
        file=sys.stderr,
    )
    sys.exit(2)

TOPIC = "/worker/position"
MSGTYPE = "geometry_msgs/msg/PointStamped"
HEADER = ["log_time_ns", "stamp_ns", "x", "y", "z"]
TIMEOUT_S = 600

# (log_time_ns, stamp_ns, x, y, z)
Row = tuple[int, int, float, float, float]


class Mismatch(Exception):
    """coworker's output differs from rosbags (or could not be obtained)."""


def read_rosbags(bag: Path) -> list[Row]:
    """All PointStamped messages of TOPIC, in log-time order, via rosbags."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    rows: list[Row] = []
    with AnyReader([bag], default_typestore=typestore) as reader:
        conns = [c for c in reader.connections if c.topic == TOPIC]
        for conn in conns:
            if conn.msgtype != MSGTYPE:
                raise Mismatch(f"topic {TOPIC} has type {conn.msgtype}, expected {MSGTYPE}")
        if not conns:
            return rows
        for conn, log_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp
            stamp_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
            p = msg.point
            rows.append((int(log_ns), stamp_ns, float(p.x), float(p.y), float(p.z)))
    return rows


def parse_int(text: str, what: str, line: int) -> int:
    text = text.strip()
    try:
        return int(text, 10)
    except ValueError:
        raise Mismatch(f"CSV line {line}: {what} {text!r} is not an integer") from None


def parse_float(text: str, what: str, line: int) -> float:
    text = text.strip()
    try:
        return float(text)
    except ValueError:
        raise Mismatch(f"CSV line {line}: {what} {text!r} is not a float") from None


def run_coworker(binary: str, bag: Path) -> list[Row]:
    """Run `binary inspect --samples bag` and parse its CSV."""
    cmd = [binary, "inspect", "--samples", str(bag)]
    try:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
        )
    except OSError as exc:  # not found, not executable, ...
        raise Mismatch(f"cannot run {binary!r}: {exc}") from None
    except subprocess.TimeoutExpired:
        raise Mismatch(f"{' '.join(cmd)} did not finish within {TIMEOUT_S} s") from None
    if proc.returncode != 0:
        err = proc.stderr.strip().splitlines()[-5:]
        raise Mismatch(
            f"{' '.join(cmd)} exited with {proc.returncode}: " + " | ".join(err)
        )

    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    if not lines:
        raise Mismatch(f"{' '.join(cmd)} printed nothing on stdout")
    records = list(csv.reader(io.StringIO("\n".join(lines))))
    header = [h.strip() for h in records[0]]
    if header != HEADER:
        raise Mismatch(f"CSV header is {','.join(header)!r}, expected {','.join(HEADER)!r}")
    rows: list[Row] = []
    for n, rec in enumerate(records[1:], start=2):
        if len(rec) != len(HEADER):
            raise Mismatch(f"CSV line {n}: {len(rec)} fields, expected {len(HEADER)}: {rec!r}")
        rows.append((
            parse_int(rec[0], "log_time_ns", n),
            parse_int(rec[1], "stamp_ns", n),
            parse_float(rec[2], "x", n),
            parse_float(rec[3], "y", n),
            parse_float(rec[4], "z", n),
        ))
    return rows


def same_float(a: float, b: float) -> bool:
    """Bit-for-bit equality of two doubles (any NaN equals any NaN)."""
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a.hex() == b.hex()  # distinguishes 0.0 from -0.0


def compare(expected: list[Row], got: list[Row]) -> None:
    """Raise Mismatch naming the first differing message index."""
    for i, (e, g) in enumerate(zip(expected, got)):
        problems = []
        if e[0] != g[0]:
            problems.append(f"log_time_ns rosbags={e[0]} coworker={g[0]}")
        if e[1] != g[1]:
            problems.append(f"stamp_ns rosbags={e[1]} coworker={g[1]}")
        for k, name in enumerate("xyz", start=2):
            if not same_float(e[k], g[k]):
                problems.append(f"{name} rosbags={e[k]!r} coworker={g[k]!r}")
        if problems:
            raise Mismatch(f"first differing message index {i}: " + "; ".join(problems))
    if len(expected) != len(got):
        i = min(len(expected), len(got))
        raise Mismatch(
            f"message count rosbags={len(expected)} coworker={len(got)} "
            f"(first differing message index {i})"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description="Compare `coworker inspect --samples` with rosbags on rosbag2 directories."
    )
    ap.add_argument("--coworker", required=True, metavar="PATH_TO_BINARY",
                    help="coworker binary to test")
    ap.add_argument("bags", nargs="+", metavar="BAG_DIR", type=Path,
                    help="rosbag2 directories (MCAP storage)")
    args = ap.parse_args(argv)

    failed = 0
    for bag in args.bags:
        if not bag.exists():
            print(f"FAIL {bag}: does not exist")
            failed += 1
            continue
        try:
            try:
                expected = read_rosbags(bag)
            except Mismatch:
                raise
            except Exception as exc:  # rosbags could not read it: a fixture problem
                print(f"ERROR {bag}: rosbags cannot read it: {type(exc).__name__}: {exc}")
                failed += 1
                continue
            got = run_coworker(args.coworker, bag)
            compare(expected, got)
        except Mismatch as exc:
            print(f"FAIL {bag}: {exc}")
            failed += 1
            continue
        print(
            f"ok   {bag}: {len(expected)} {TOPIC} messages identical "
            f"(log time, stamp, x/y/z) in coworker and rosbags {version('rosbags')}"
        )

    if failed:
        print(f"{failed} of {len(args.bags)} bag(s) differ")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
