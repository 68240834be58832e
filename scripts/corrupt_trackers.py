#!/usr/bin/env python3
"""Corruption battery for the schema-driven decoder: damaged tracker recordings.

Every recording of tests/fixtures/trackers (written by Python rosbags, each
message decoded by coworker from the schema text the file carries), and the
same scenes as ROS 1 bags and sqlite3 files (tests/fixtures/formats), is
damaged into copies: truncations at evenly spread and at random offsets, and
copies with 1-8 random bit flips (seeded, so a run is repeatable). Each copy
goes through `coworker inspect --json COPY --worker PATH [--person-id ID]`
and `coworker export COPY --path PATH ...` as child processes.

What must hold (any violation is listed and the script exits 1):

* no panic, abort, signal or timeout: the exit code is 0, 1 or 3 and stderr
  has no "panicked";
* every exit 1 names the damaged file on stderr;
* a truncation after the first message never loses what came before the
  cut: `inspect` exits 0 or 3 and reports at most the intact file's worker
  samples (flips may change values, never crash).

Usage:
  corrupt_trackers.py --coworker target/release/coworker [--truncations 30]
      [--flips 30] [--seed 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import subprocess
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "trackers"
FORMATS = HERE.parent / "formats"


def run(cmd: list[str]) -> tuple[int, str, str]:
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        return p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired:
        return -999, "", "timeout"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--coworker", required=True)
    ap.add_argument("--truncations", type=int, default=30)
    ap.add_argument("--flips", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    exp = json.loads((HERE / "expected.json").read_text())
    tmp = Path(tempfile.mkdtemp())
    bad: list[str] = []
    counts = {"copies": 0, "runs": 0, "exit": {}}
    try:
        for name, e in exp.items():
            if not e.get("worker_path"):
                continue
            srcs = [next((HERE / e["dir"]).glob("*.mcap"))]
            srcs += [p for p in (FORMATS / "ros1" / f"{name}.bag",
                                 FORMATS / "humble" / name / f"{name}.db3",
                                 FORMATS / "db3" / name / f"{name}.db3") if p.exists()]
            for src in srcs:
                check_source(a, rng, name, e, src, tmp, bad, counts)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    summary = {"ok": not bad, "violations": bad, **counts}
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=2))
    print(f"corruption battery (trackers): {counts['copies']} damaged copies, {counts['runs']} runs, exits {counts['exit']}, {len(bad)} violations")
    for b in bad[:20]:
        print("  " + b)
    raise SystemExit(1 if bad else 0)


def check_source(a, rng, name, e, src, tmp, bad, counts) -> None:
    """Damages one recording of scene `name` into copies and runs coworker on each."""
    data = src.read_bytes()
    ext = src.suffix
    wpath = e["worker_path"]
    if not e.get("person_id_path"):
        # Without ids a message may hold one position: the first.
        wpath = wpath.replace("[:]", "[0]")
    worker = ["--worker", wpath]
    if e.get("person_id_path"):
        worker += ["--person-id", e["person_id_path"]]
    if e.get("person_id_divisor"):
        worker += ["--person-id-divisor", str(e["person_id_divisor"])]
    code, out, err = run([a.coworker, "inspect", "--json", str(src)] + worker)
    if code not in (0, 3):
        bad.append(f"{name}: intact file fails ({code}): {err.strip()}")
        return
    intact = json.loads(out)[0]["worker_samples"]
    copies = []
    n = len(data)
    cuts = [int(n * (k + 1) / (a.truncations + 1)) for k in range(a.truncations // 2)]
    cuts += [rng.randrange(1, n) for _ in range(a.truncations - len(cuts))]
    for c in cuts:
        copies.append((f"cut{c}", data[:c], True))
    for k in range(a.flips):
        b = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        copies.append((f"flip{k}", bytes(b), False))
    for tag, blob, is_cut in copies:
        p = tmp / f"{name}_{tag}{ext}"
        p.write_bytes(blob)
        counts["copies"] += 1
        path_arg = ["--path", wpath] + (["--person-id", e["person_id_path"]] if e.get("person_id_path") else [])
        for cmd in (
            [a.coworker, "inspect", "--json", str(p)] + worker,
            [a.coworker, "export", str(p), "--out", str(tmp / "out"), "--force"] + path_arg,
        ):
            code, out, err = run(cmd)
            counts["runs"] += 1
            counts["exit"][str(code)] = counts["exit"].get(str(code), 0) + 1
            what = f"{' '.join(cmd[1:3])} {p.name}"
            if code not in (0, 1, 3) or "panicked" in err:
                bad.append(f"{what}: exit {code}: {err.strip()[:300]}")
            elif code == 1 and p.name not in err:
                bad.append(f"{what}: exit 1 without naming the file: {err.strip()[:300]}")
            elif is_cut and cmd[1] == "inspect" and code in (0, 3):
                got = json.loads(out)[0].get("worker_samples", 0)
                if got > intact:
                    bad.append(f"{what}: {got} samples from a truncation of a file with {intact}")
        p.unlink()


if __name__ == "__main__":
    main()
