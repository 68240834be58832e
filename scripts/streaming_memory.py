#!/usr/bin/env python3
"""Peak resident memory of `coworker inspect` (the point fast path and a
message path through the schema-driven decoder) and `coworker learn` on a large
recording (made by make_big_recording.py): both stream the file through a
fixed buffer, so their peak stays far below the file's size.

  streaming_memory.py --coworker BIN [--gb 1.0] [--limit-mb 150] [--keep FILE]

Exits 1 when a command fails or its peak RSS exceeds --limit-mb.
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def measured(cmd: list[str]) -> tuple[int, float, float]:
    """(exit code, peak RSS MB, wall s) of a child, from wait4's rusage."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    err = p.stderr.read().decode() if p.stderr else ""
    code = os.waitstatus_to_exitcode(status)
    if code not in (0, 3):
        print(err, file=sys.stderr)
    return code, ru.ru_maxrss / 1024.0, wall


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--coworker", required=True)
    ap.add_argument("--gb", type=float, default=1.0)
    ap.add_argument("--limit-mb", type=float, default=150.0)
    ap.add_argument("--cell", default=str(HERE.parent / "datasets/paper-cell/cell.toml"))
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="coworker-big-"))
    bad = 0
    try:
        ds = tmp / "ds"
        (ds / "X").mkdir(parents=True)
        rec = ds / "X" / "big.mcap"
        subprocess.run(
            [sys.executable, str(HERE / "make_big_recording.py"), str(rec), "--gb", str(a.gb)], check=True
        )
        shutil.copy(a.cell, ds / "cell.toml")
        (ds / "manifest.toml").write_text(
            'format = "coworker.manifest"\nschema_version = 1\nname = "big"\ncell = "cell.toml"\n\n'
            '[[trial]]\nparticipant = "X"\nindex = 1\nlabel = "regular"\nrole = "learn"\npath = "X/big.mcap"\n'
        )
        size_mb = rec.stat().st_size / 1e6
        for name, cmd in [
            ("inspect", [a.coworker, "inspect", str(rec)]),
            # the same worker through the schema-driven decoder and a message path
            ("inspect --worker", [a.coworker, "inspect", str(rec), "--worker", "/worker/position.point"]),
            ("learn", [a.coworker, "learn", str(ds), "--out", str(tmp / "models")]),
        ]:
            code, rss, wall = measured(cmd)
            ok = code in (0, 3) and rss <= a.limit_mb
            bad += not ok
            print(
                f"{name:16s} {size_mb:7.0f} MB recording: peak RSS {rss:6.1f} MB, {wall:6.2f} s wall, "
                f"exit {code} {'ok' if ok else 'FAIL (limit %.0f MB)' % a.limit_mb}"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
