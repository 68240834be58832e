#!/usr/bin/env python3
"""Checks a sharded run against the single-machine run of the same dataset.

    scale/ci_check.py ray   --coworker BIN --dataset D --single DIR --work W --shards 5
    scale/ci_check.py slurm --coworker BIN --dataset D --single DIR --work W --shards 5

ray: runs scale/ray_run.py on the running Ray cluster (address auto); while
it runs, SIGKILLs one shard's coworker child once that shard is simulating
(the driver's task fails and Ray reruns it; the rerun resumes). Then checks
that the report's tables equal the single-machine run's byte for byte, that
the partitioned tables read by DuckDB as one table equal the single run's
row for row (trial read as an integer and, with hive_types, as the exact
string), and that a rerun of the driver computes no stage.

slurm: submits scale/slurm_array.sh to the running Slurm cluster, waits for
the array and the report job, and checks the tables the same way.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
TABLES = ("deliveries", "prediction", "learning")


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def compare_reports(single, sharded):
    a, b = Path(single) / "report" / "tables", Path(sharded) / "report" / "tables"
    names = sorted(p.name for p in a.glob("*.csv"))
    if not names:
        fail(f"{a}: no tables")
    for n in names:
        if not (b / n).is_file():
            fail(f"{b / n} missing")
        if (a / n).read_bytes() != (b / n).read_bytes():
            fail(f"report table {n} differs between {single} and {sharded}")
    print(f"report: {len(names)} tables equal byte for byte")


def readings(run_dir, table):
    """The table read four ways: DuckDB as it infers the keys (trial=03
    stays VARCHAR, its detection keeps leading zeros; trial=10 is BIGINT), DuckDB with
    hive_types BIGINT, pyarrow as it infers them (int32) and pyarrow with a
    string schema for the exact partition names. Each: (types of the keys,
    rows sorted)."""
    import duckdb
    import pyarrow as pa
    import pyarrow.dataset as ds

    out = {}
    con = duckdb.connect()
    for name, opts in (("duckdb", ""), ("duckdb_bigint", ", hive_types = {'participant': VARCHAR, 'trial': BIGINT}")):
        r = con.sql(f"SELECT * FROM read_parquet('{run_dir}/{table}/*/*/*.parquet', hive_partitioning = true{opts})")
        types = dict(zip(r.columns, (str(t) for t in r.types)))
        out[name] = ((types["participant"], types["trial"]), sorted(r.fetchall(), key=repr))
    for name, part in (("pyarrow", "hive"),
                       ("pyarrow_string", ds.partitioning(pa.schema([("participant", pa.string()), ("trial", pa.string())]),
                                                          flavor="hive"))):
        t = ds.dataset(f"{run_dir}/{table}", format="parquet", partitioning=part).to_table()
        rows = sorted((tuple(r.values()) for r in t.to_pylist()), key=repr)
        out[name] = ((str(t.schema.field("participant").type), str(t.schema.field("trial").type)), rows)
    return out


def compare_partitions(single, sharded):
    # DuckDB's own detection reads trial=03 as VARCHAR (it keeps leading
    # zeros) but trial=10 as BIGINT: pass hive_types for a stable type.
    want = {"duckdb": None, "duckdb_bigint": ("VARCHAR", "BIGINT"),
            "pyarrow": ("string", "int32"), "pyarrow_string": ("string", "string")}
    for t in TABLES:
        a, b = readings(single, t), readings(sharded, t)
        for name, (types, rows) in a.items():
            if want[name] is not None and types != want[name]:
                fail(f"{t}: {name} reads the keys as {types}, expected {want[name]}")
            if not rows:
                fail(f"{single}/{t}: no rows")
            if b[name] != (types, rows):
                fail(f"{t}: {name}: the sharded run's {len(b[name][1])} rows differ from the single run's {len(rows)}")
        print(f"{t}: {len(a['duckdb'][1])} rows equal row for row, read by DuckDB and pyarrow "
              f"(trial as {', '.join(f'{n} {a[n][0][1]}' for n in want)})")


def shard_docs(run_dir):
    return [json.loads(p.read_text()) for p in sorted((Path(run_dir) / "shards").glob("shard-*.json"))]


def killer(shard, count, run_dir, state):
    """SIGKILLs the coworker child of one shard once it is simulating."""
    log = Path(run_dir) / "logs" / f"shard-{shard}-of-{count}.log"
    pattern = f"--shard {shard}/{count}"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 600 and not state.get("stop"):
        # The stage line "== predict and simulate (...)": learning is done.
        if log.is_file() and "simulate (" in log.read_text(errors="replace"):
            out = subprocess.run(["pgrep", "-f", "--", pattern], capture_output=True, text=True).stdout.split()
            for pid in out:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                if cmdline and cmdline[0].endswith(b"coworker") and b"run" in cmdline:
                    time.sleep(1.0)  # a few simulations in
                    os.kill(int(pid), signal.SIGKILL)
                    state["killed"] = int(pid)
                    print(f"killed shard {shard}/{count}'s coworker (pid {pid}) with SIGKILL", flush=True)
                    return
        time.sleep(0.2)


def check_ray(a):
    out = Path(a.work) / "ray"
    r = subprocess.run([sys.executable, str(HERE / "ray_run.py"), a.dataset, "--out", str(out), "--shards", "0",
                        "--coworker", a.coworker], text=True, capture_output=True)
    if r.returncode != 2 or "at least one shard" not in r.stderr:
        fail(f"ray_run.py --shards 0: exit {r.returncode}, {r.stderr.strip()!r}")
    driver = [sys.executable, str(HERE / "ray_run.py"), a.dataset, "--out", str(out), "--shards", str(a.shards),
              "--coworker", a.coworker, "--address", a.ray_address,
              "--summary-json", str(Path(a.work) / "ray-summary.json")]
    victim = a.shards // 2
    state = {}
    th = threading.Thread(target=killer, args=(victim, a.shards, out, state), daemon=True)
    th.start()
    r = subprocess.run(driver, text=True)
    state["stop"] = True
    if r.returncode not in (0, 3):
        fail(f"ray driver exited {r.returncode}")
    if "killed" not in state:
        fail(f"shard {victim}/{a.shards} was never seen simulating, so it was not killed")
    doc = next(d for d in shard_docs(out) if d["index"] == victim and d["count"] == a.shards)
    if doc["status"] != "done" or doc["skipped"] == 0:
        fail(f"the retried shard {victim}/{a.shards} did not resume: {doc['computed']} computed, {doc['skipped']} skipped")
    print(f"shard {victim}/{a.shards} was retried by Ray and resumed ({doc['skipped']} stages up to date, "
          f"{doc['computed']} computed)")
    compare_reports(a.single, out)
    compare_partitions(a.single, out)
    r = subprocess.run(driver, text=True, capture_output=True)
    if r.returncode not in (0, 3):
        fail(f"ray driver rerun exited {r.returncode}: {r.stderr}")
    docs = [d for d in shard_docs(out) if d["count"] == a.shards]
    if any(d["computed"] for d in docs) or "nothing to do" not in r.stdout:
        fail(f"the rerun computed stages: {[(d['shard'], d['computed']) for d in docs]}\n{r.stdout}")
    print(f"rerun: every shard up to date ({sum(d['skipped'] for d in docs)} stages skipped), nothing recomputed")


def check_slurm(a):
    out = Path(a.work) / "slurm"
    env = dict(os.environ, COWORKER=a.coworker)
    # Bad input is refused before anything is submitted.
    for args, says in ((["submit", a.dataset, str(out), "0"], "at least one shard"),
                       (["task", a.dataset, str(out), "5"], "SLURM_ARRAY_TASK_ID is not set")):
        r = subprocess.run(["bash", str(HERE / "slurm_array.sh"), *args], text=True, capture_output=True,
                           env={k: v for k, v in env.items() if k != "SLURM_ARRAY_TASK_ID"})
        if r.returncode == 0 or says not in r.stderr:
            fail(f"slurm_array.sh {' '.join(args)}: exit {r.returncode}, {r.stderr.strip()!r}")
    if out.exists():
        fail(f"{out}: a refused submission created it")
    r = subprocess.run(["bash", str(HERE / "slurm_array.sh"), "submit", a.dataset, str(out), str(a.shards)],
                       text=True, capture_output=True, env=env)
    if r.returncode != 0:
        fail(f"slurm submit: {r.stderr}")
    print(r.stdout.strip())
    t0 = time.monotonic()
    while subprocess.run(["squeue", "-h"], capture_output=True, text=True).stdout.strip():
        if time.monotonic() - t0 > 900:
            fail("slurm jobs still queued after 900 s")
        time.sleep(1)
    print(f"slurm: array and report jobs finished in {time.monotonic() - t0:.1f} s")
    if not (out / "report" / "index.html").is_file():
        logs = "\n".join(p.read_text() for p in sorted((out / "logs").glob("slurm-*.out")))
        fail(f"slurm: no report written; job logs:\n{logs[-4000:]}")
    compare_reports(a.single, out)
    compare_partitions(a.single, out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("engine", choices=["ray", "slurm"])
    ap.add_argument("--coworker", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--single", required=True, help="the single-machine run directory of the dataset")
    ap.add_argument("--work", required=True)
    ap.add_argument("--shards", type=int, default=5)
    ap.add_argument("--ray-address", default="auto", help="the Ray cluster (ray check)")
    a = ap.parse_args()
    a.coworker = os.path.abspath(a.coworker)
    a.dataset = os.path.abspath(a.dataset)
    Path(a.work).mkdir(parents=True, exist_ok=True)
    (check_ray if a.engine == "ray" else check_slurm)(a)
    print(f"{a.engine}: OK")


if __name__ == "__main__":
    main()
