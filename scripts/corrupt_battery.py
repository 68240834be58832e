#!/usr/bin/env python3
"""Corruption battery: damaged recordings from three writers through the CLI.

The same worker walk (a trial of the shipped dataset, read with `coworker
inspect --samples`) is written by three writers:

* coworker  - the dataset's own rosbag2 MCAP file (coworker's writer);
* rosbags   - Python rosbags' rosbag2 writer (MCAP storage plugin);
* mcap_ros2 - Python mcap-ros2-support over mcap's writer, zstd chunks of 4 KiB.

Each file is damaged into copies: truncations at evenly spread and at random
offsets, and copies with 1-8 random bit flips (seeded, so a run is
repeatable). `coworker inspect --json FILE` and `coworker learn` (on a
one-trial dataset holding the copy) run on every copy as child processes.

What must hold (any violation is listed and the script exits 1):

* no panic, abort, signal or timeout: the exit code is 0, 1 or 3 and stderr
  has no "panicked";
* every exit 1 names the damaged file on stderr;
* a truncation is salvaged exactly: `inspect` exits 3 and reports as many
  worker messages as the intact file holds complete before the cut (counted
  here by walking the intact file's records: a message counts if its record
  ends at or before the cut, and for a compressed chunk only if the whole
  chunk does); a cut inside the magic or header is exit 1;
* `learn` on a truncation that keeps enough samples to learn from (at least
  --learn-min messages) exits 3, with the truncation named in its warning.

Usage:
  corrupt_battery.py --coworker target/release/coworker \\
      --trial datasets/paper-cell/A/trial_01 --cell datasets/paper-cell/cell.toml \\
      [--truncations 100] [--flips 100] [--seed 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import random
import shutil
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import zstandard
import lz4.frame

TOPIC = "/worker/position"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
SEP = "=" * 80
POINT_STAMPED_MSGDEF = "\n".join(
    [
        "std_msgs/Header header",
        "geometry_msgs/Point point",
        SEP,
        "MSG: geometry_msgs/Point",
        "float64 x",
        "float64 y",
        "float64 z",
        SEP,
        "MSG: std_msgs/Header",
        "builtin_interfaces/Time stamp",
        "string frame_id",
        SEP,
        "MSG: builtin_interfaces/Time",
        "int32 sec",
        "uint32 nanosec",
    ]
)
MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 1, 3, 4, 5, 6, 0x0F


# --------------------------------------------------------------------------
# Sources
# --------------------------------------------------------------------------


def samples_of(coworker: str, trial: Path) -> list[tuple[int, int, float, float, float]]:
    out = subprocess.run(
        [coworker, "inspect", "--samples", str(trial)], check=True, capture_output=True, text=True
    ).stdout
    rows = list(csv.reader(io.StringIO(out)))
    return [(int(r[0]), int(r[1]), float(r[2]), float(r[3]), float(r[4])) for r in rows[1:]]


def write_rosbags(dir_: Path, samples) -> Path:
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    bag = dir_ / "rosbags_bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(TOPIC, POINT_STAMPED, typestore=ts)
        for log_ns, stamp_ns, x, y, z in samples:
            msg = t[POINT_STAMPED](
                header=t["std_msgs/msg/Header"](
                    stamp=t["builtin_interfaces/msg/Time"](
                        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
                    ),
                    frame_id="lrf",
                ),
                point=t["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            )
            w.write(conn, log_ns, ts.serialize_cdr(msg, POINT_STAMPED))
    files = sorted(bag.glob("*.mcap"))
    assert len(files) == 1, files
    return files[0]


def write_mcap_ros2(dir_: Path, samples) -> Path:
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    p = dir_ / "mcap_ros2.mcap"
    with p.open("wb") as f:
        w = Writer(f, chunk_size=4096, compression=CompressionType.ZSTD)
        schema = w.register_msgdef(POINT_STAMPED, POINT_STAMPED_MSGDEF)
        for seq, (log_ns, stamp_ns, x, y, z) in enumerate(samples):
            w.write_message(
                TOPIC,
                schema,
                {
                    "header": {
                        "stamp": {
                            "sec": stamp_ns // 1_000_000_000,
                            "nanosec": stamp_ns % 1_000_000_000,
                        },
                        "frame_id": "lrf",
                    },
                    "point": {"x": x, "y": y, "z": z},
                },
                log_time=log_ns,
                publish_time=log_ns,
                sequence=seq,
            )
        w.finish()
    return p


# --------------------------------------------------------------------------
# Record walk of an intact file: complete worker messages before a cut
# --------------------------------------------------------------------------


def _string(b: bytes, at: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", b, at)
    return b[at + 4 : at + 4 + n].decode(), at + 4 + n


def walk(data: bytes) -> tuple[int, list[int]]:
    """(end offset of the header record, end offsets of each worker message's
    enclosing record - the message record itself or its chunk)."""
    assert data[:8] == MAGIC
    worker: set[int] = set()
    ends: list[int] = []
    header_end = 0

    def records(b: bytes, at: int, stop: int):
        while at + 9 <= stop:
            op = b[at]
            (n,) = struct.unpack_from("<Q", b, at + 1)
            yield op, b[at + 9 : at + 9 + n], at + 9 + n
            at += 9 + n

    def channel(body: bytes) -> None:
        (cid,) = struct.unpack_from("<H", body, 0)
        topic, _ = _string(body, 4)
        if topic == TOPIC:
            worker.add(cid)

    for op, body, end in records(data, 8, len(data)):
        if op == OP_HEADER:
            header_end = end
        elif op == OP_CHANNEL:
            channel(body)
        elif op == OP_MESSAGE:
            if struct.unpack_from("<H", body, 0)[0] in worker:
                ends.append(end)
        elif op == OP_CHUNK:
            at = 8 + 8 + 8 + 4
            comp, at = _string(body, at)
            (clen,) = struct.unpack_from("<Q", body, at)
            raw = body[at + 8 : at + 8 + clen]
            # An uncompressed chunk streams: a message in it is complete once
            # its own record is, not the whole chunk.
            raw_at = end - len(body) + at + 8
            if comp == "zstd":
                raw = zstandard.ZstdDecompressor().decompress(raw, max_output_size=1 << 30)
            elif comp == "lz4":
                raw = lz4.frame.decompress(raw)
            else:
                assert comp == "", comp
            for iop, ibody, iend in records(raw, 0, len(raw)):
                if iop == OP_CHANNEL:
                    channel(ibody)
                elif iop == OP_MESSAGE and struct.unpack_from("<H", ibody, 0)[0] in worker:
                    ends.append(raw_at + iend if comp == "" else end)
        elif op == OP_DATA_END:
            break
    return header_end, ends


# --------------------------------------------------------------------------
# Runs
# --------------------------------------------------------------------------


def run(cmd: list[str], timeout: float) -> tuple[int | None, str, str]:
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        return p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired:
        return None, "", "timeout"


def one_trial_dataset(root: Path, cell: Path, recording: Path) -> Path:
    ds = root / "dataset"
    if ds.exists():
        shutil.rmtree(ds)
    (ds / "X").mkdir(parents=True)
    shutil.copy(cell, ds / "cell.toml")
    shutil.copy(recording, ds / "X" / recording.name)
    (ds / "manifest.toml").write_text(
        'format = "coworker.manifest"\nschema_version = 1\nname = "battery"\ncell = "cell.toml"\n\n'
        f'[[trial]]\nparticipant = "X"\nindex = 1\nlabel = "regular"\nrole = "learn"\npath = "X/{recording.name}"\n'
    )
    return ds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--coworker", required=True)
    ap.add_argument("--trial", required=True, type=Path)
    ap.add_argument("--cell", required=True, type=Path)
    ap.add_argument("--truncations", type=int, default=100, help="per writer")
    ap.add_argument("--flips", type=int, default=100, help="per writer")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--learn-min", type=int, default=200)
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--keep", type=Path, help="copy every failing file here")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    tmp = Path(tempfile.mkdtemp(prefix="coworker-battery-"))
    failures: list[str] = []
    stats: dict[str, dict] = {}
    try:
        samples = samples_of(a.coworker, a.trial)
        own = sorted(a.trial.glob("*.mcap")) if a.trial.is_dir() else [a.trial]
        sources = {
            "coworker": own[0],
            "rosbags": write_rosbags(tmp, samples),
            "mcap_ros2": write_mcap_ros2(tmp, samples),
        }
        for writer, src in sources.items():
            data = src.read_bytes()
            header_end, ends = walk(data)
            if len(ends) != len(samples):
                failures.append(f"{writer}: record walk found {len(ends)} worker messages, expected {len(samples)}")
            cuts = sorted(
                set(
                    [int(len(data) * (i + 0.5) / a.truncations) for i in range(a.truncations // 2)]
                    + [rng.randrange(1, len(data)) for _ in range(a.truncations - a.truncations // 2)]
                )
            )
            s = stats.setdefault(
                writer,
                {"bytes": len(data), "messages": len(ends), "files": 0, "exit": {}, "salvaged": 0, "learned": 0},
            )
            work = tmp / writer
            work.mkdir()
            cases: list[tuple[str, bytes, int | None]] = [(f"cut{c}", data[:c], c) for c in cuts]
            for i in range(a.flips):
                b = bytearray(data)
                for _ in range(rng.randint(1, 8)):
                    pos = rng.randrange(len(b))
                    b[pos] ^= 1 << rng.randrange(8)
                cases.append((f"flip{i:03d}", bytes(b), None))
            for name, bytes_, cut in cases:
                f = work / f"{writer}_{name}.mcap"
                f.write_bytes(bytes_)
                s["files"] += 1
                where = f"{writer} {name}"
                code, out, err = run([a.coworker, "inspect", "--json", str(f)], a.timeout)
                s["exit"][str(code)] = s["exit"].get(str(code), 0) + 1
                bad = code not in (0, 1, 3) or "panicked" in err
                if bad:
                    failures.append(f"{where}: inspect exit {code}: {err.strip()[:300]}")
                    continue
                if code == 1 and f.name not in err:
                    failures.append(f"{where}: inspect error does not name the file: {err.strip()[:300]}")
                if cut is not None:
                    expect = sum(1 for e in ends if e <= cut)
                    if cut < header_end:
                        if code != 1:
                            failures.append(f"{where}: cut inside the header, inspect exit {code} (expected 1)")
                    elif code != 3:
                        failures.append(f"{where}: truncation, inspect exit {code} (expected 3): {err.strip()[:200]}")
                    else:
                        got = json.loads(out)[0]
                        n = next((t["count"] for t in got["topics"] if t["name"] == TOPIC), 0)
                        if n != expect:
                            failures.append(f"{where}: salvaged {n} worker messages, {expect} are complete before the cut")
                        else:
                            s["salvaged"] += 1
                # learn on a one-trial dataset holding the damaged copy
                ds = one_trial_dataset(tmp, a.cell, f)
                code, _, err = run(
                    [a.coworker, "learn", str(ds), "--out", str(tmp / "models"), "--force"], a.timeout
                )
                shutil.rmtree(tmp / "models", ignore_errors=True)
                if code not in (0, 1, 3) or "panicked" in err:
                    failures.append(f"{where}: learn exit {code}: {err.strip()[:300]}")
                    continue
                if code == 1 and f.name not in err:
                    failures.append(f"{where}: learn error does not name the file: {err.strip()[:300]}")
                if cut is not None and cut >= header_end and sum(1 for e in ends if e <= cut) >= a.learn_min:
                    if code != 3 or "truncated" not in err:
                        failures.append(f"{where}: learn on a salvageable truncation exit {code}: {err.strip()[:300]}")
                    else:
                        s["learned"] += 1
                if a.keep and failures and failures[-1].startswith(where + ":"):
                    a.keep.mkdir(parents=True, exist_ok=True)
                    shutil.copy(f, a.keep / f.name)
                f.unlink()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    total = sum(s["files"] for s in stats.values())
    for w, s in stats.items():
        print(
            f"{w:10s} {s['bytes']:7d} bytes {s['messages']:4d} msgs: {s['files']} damaged copies, "
            f"inspect exits {dict(sorted(s['exit'].items()))}, {s['salvaged']} truncations salvaged exactly, "
            f"{s['learned']} learned with a warning"
        )
    print(f"{total} damaged files, {len(failures)} failures")
    for m in failures[:50]:
        print("FAIL", m)
    if a.json:
        a.json.write_text(json.dumps({"files": total, "failures": failures, "writers": stats}, indent=2))
    return 1 if failures or total == 0 else 0


if __name__ == "__main__":
    sys.exit(main())
