#!/usr/bin/env python3
"""Corruption battery for the audit's robot readers (JointState and TF link frames).

Usage:
    .venv/bin/python scripts/corrupt_audit.py --coworker PATH [--truncations N] [--flips N] [--seed S]

Damages the MCAP file of the shipped recording datasets/recorded-cell/A/trial_11.record
(the worker, sensor_msgs/JointState at 125 Hz and /tf): N truncations (half evenly
spaced, half random) and N copies with 1-8 flipped bits each, and runs on every copy

    coworker audit COPY --cell datasets/recorded-cell/cell.toml --out TMP --force

once with the robot from the joints and once from TF (`[robot] link_frames`). The
contract: exit 0, 1 or 3 and never a panic; exit 1 names the damaged file; a
truncated copy audits no more person samples and reads no more robot messages than
the intact file. Prints one summary line; exit status 1 on any violation.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import subprocess
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REC = ROOT / "datasets" / "recorded-cell"


def run(cmd):
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        return p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired:
        return -999, "", "timeout"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--coworker", required=True)
    ap.add_argument("--truncations", type=int, default=12)
    ap.add_argument("--flips", type=int, default=12)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    src = next((REC / "A" / "trial_11.record").glob("*.mcap"))
    data = src.read_bytes()
    tmp = Path(tempfile.mkdtemp())
    bad: list[str] = []
    counts = {"copies": 0, "runs": 0, "exit": {}}
    try:
        cells = {"joints": REC / "cell.toml", "tf": tmp / "cell_tf.toml"}
        cells["tf"].write_text((REC / "cell.toml").read_text()
                               + '\n[robot]\nlink_frames = ["arm_base", "forearm", "tool"]\n')
        intact = {}
        for k, c in cells.items():
            out = tmp / f"intact_{k}"
            code, _, err = run([a.coworker, "audit", str(src), "--cell", str(c), "--out", str(out)])
            if code not in (0, 3):
                raise SystemExit(f"intact recording fails ({k}, exit {code}): {err.strip()}")
            intact[k] = json.loads((out / "audit-summary.json").read_text())["recordings"][0]
        n = len(data)
        copies = [(f"cut{c}", data[:c], True) for c in
                  [int(n * (k + 1) / (a.truncations + 1)) for k in range(a.truncations // 2)]
                  + [rng.randrange(1, n) for _ in range(a.truncations - a.truncations // 2)]]
        for k in range(a.flips):
            b = bytearray(data)
            for _ in range(rng.randint(1, 8)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
            copies.append((f"flip{k}", bytes(b), False))
        for tag, blob, is_cut in copies:
            p = tmp / f"trial_11_{tag}.mcap"
            p.write_bytes(blob)
            counts["copies"] += 1
            for k, c in cells.items():
                out = tmp / "out"
                code, _, err = run([a.coworker, "audit", str(p), "--cell", str(c), "--out", str(out), "--force"])
                counts["runs"] += 1
                counts["exit"][str(code)] = counts["exit"].get(str(code), 0) + 1
                what = f"audit ({k}) {p.name}"
                if code not in (0, 1, 3) or "panicked" in err:
                    bad.append(f"{what}: exit {code}: {err.strip()[:300]}")
                elif code == 1 and p.name not in err:
                    bad.append(f"{what}: exit 1 without naming the file: {err.strip()[:300]}")
                elif is_cut and code in (0, 3):
                    r = json.loads((out / "audit-summary.json").read_text())["recordings"][0]
                    for f in ("samples", "robot_messages"):
                        if r[f] > intact[k][f]:
                            bad.append(f"{what}: {f} {r[f]} from a truncation of a file with {intact[k][f]}")
            p.unlink()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"corruption battery (audit): {counts['copies']} damaged copies, {counts['runs']} runs, "
          f"exits {counts['exit']}, {len(bad)} violations")
    for b in bad[:20]:
        print("  " + b)
    raise SystemExit(1 if bad else 0)


if __name__ == "__main__":
    main()
