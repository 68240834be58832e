#!/usr/bin/env python3
"""Run a coworker dataset sharded on a Ray cluster.

One Ray task per shard; each task runs the one `coworker` binary

    coworker run DATASET --shard I/K --out DIR

as a child process with RAYON_NUM_THREADS set to the task's CPUs. A task
whose child fails (an exit code other than 0 or 3, e.g. killed) raises, and
Ray reruns it (`max_retries`, `retry_exceptions=True`); the rerun resumes:
`coworker run` skips every stage whose key is unchanged. When every shard is
done the driver runs `coworker report DIR`, which merges the shards into one
run (the same tables and plots as a single-machine run).

The dataset, the run directory and the binary must be at the same paths on
every node (a shared filesystem); the driver only passes paths.

    ray start --head --num-cpus 1 --include-dashboard false   # on the head
    ray start --address HEAD:6379 --num-cpus 1                 # on each worker
    python scale/ray_run.py datasets/paper-cell --out runs/paper-cell --shards 5

Exit code: 0 (no warnings), 3 (finished with warnings, as `coworker run`),
1 (a shard failed after its retries, or the report failed).
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import ray


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", help="dataset directory (manifest.toml, cell.toml)")
    ap.add_argument("--out", required=True, help="run directory, on a filesystem every node sees")
    ap.add_argument("--shards", type=int, required=True, help="K: number of shards (tasks)")
    ap.add_argument("--coworker", default=None,
                    help="the coworker binary (default: target/release/coworker beside this script's repository)")
    ap.add_argument("--address", default="auto",
                    help="Ray cluster address (default: auto, the running cluster; 'local' starts one in this process)")
    ap.add_argument("--cpus-per-task", type=float, default=1.0, help="num_cpus of each task (and RAYON_NUM_THREADS)")
    ap.add_argument("--max-retries", type=int, default=3, help="reruns of a failed shard task")
    ap.add_argument("--force", action="store_true",
                    help="recompute every stage (the stage marks are removed before the shards start)")
    ap.add_argument("--extra", default="", help="further `coworker run` options, space-separated (e.g. '--seed 2')")
    ap.add_argument("--summary-json", default=None, help="also write the per-shard results (wall time, peak memory) here")
    return ap.parse_args(argv)


def default_binary():
    return str(Path(__file__).resolve().parent.parent / "target" / "release" / "coworker")


@ray.remote
def run_shard(binary, dataset, out, index, count, threads, extra):
    """One shard: the coworker child process; raises if it fails so Ray retries."""
    env = dict(os.environ)
    env["RAYON_NUM_THREADS"] = str(threads)
    cmd = [binary, "run", dataset, "--shard", f"{index}/{count}", "--out", out]
    cmd += [a for a in extra.split() if a]
    t0 = time.monotonic()
    with tempfile.TemporaryFile("w+") as so, tempfile.TemporaryFile("w+") as se:
        # The child dies with this worker (PR_SET_PDEATHSIG), so a task Ray
        # cancels or a worker that dies never leaves a coworker holding the
        # shard's lock against the retry.
        child = subprocess.Popen(cmd, stdout=so, stderr=se, env=env, text=True, preexec_fn=die_with_parent)
        try:
            # wait4: this child's own peak memory (a Ray worker runs many tasks).
            _, status, usage = os.wait4(child.pid, 0)
        except BaseException:
            child.kill()
            child.wait()
            raise
        child.returncode = rc = os.waitstatus_to_exitcode(status)
        so.seek(0)
        se.seek(0)
        out_text, err_text = so.read(), se.read()
    wall = time.monotonic() - t0
    if rc not in (0, 3):
        raise RuntimeError(
            f"shard {index}/{count}: coworker exited with {rc} "
            f"({'killed by signal ' + str(-rc) if rc < 0 else 'error'}): {err_text.strip()[-2000:]}"
        )
    doc = json.loads((Path(out) / "shards" / f"shard-{index}-of-{count}.json").read_text())
    return {
        "shard": f"{index}/{count}",
        "rc": rc,
        "wall_s": wall,
        "peak_rss_mb": peak_rss_mb(usage),
        "participants": doc["participants"],
        "computed": doc["computed"],
        "skipped": doc["skipped"],
        "node": ray.get_runtime_context().get_node_id(),
        "stdout": out_text.strip().splitlines()[-2:],
    }


def die_with_parent():
    """In the child before exec: SIGKILL when the parent (the Ray worker) dies."""
    import ctypes
    import signal
    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def peak_rss_mb(usage):
    """ru_maxrss is in KiB on Linux."""
    return usage.ru_maxrss / 1024.0


def report_newer_than_stages(out, index):
    """Whether the report was rendered after the last stage was computed
    (a stage mark is written only when its stage is; stages/run.json is
    rewritten by every shard and does not count)."""
    if not index.is_file():
        return False
    marks = [p.stat().st_mtime for p in (Path(out) / "stages").rglob("*.json") if p.name != "run.json"
             or p.parent != Path(out) / "stages"]
    return not marks or index.stat().st_mtime > max(marks)


def main(argv=None):
    a = parse_args(argv)
    if a.shards < 1:
        print(f"--shards {a.shards}: a run has at least one shard", file=sys.stderr)
        return 2
    binary = os.path.abspath(a.coworker or default_binary())
    if not os.access(binary, os.X_OK):
        print(f"{binary}: no coworker binary there (cargo build --release, or pass --coworker)", file=sys.stderr)
        return 2
    dataset, out = os.path.abspath(a.dataset), os.path.abspath(a.out)
    if a.address == "local":
        ray.init(include_dashboard=False, configure_logging=False, log_to_driver=False)
    else:
        ray.init(address=a.address, configure_logging=False, log_to_driver=False)
    threads = max(1, int(a.cpus_per_task))
    task = run_shard.options(num_cpus=a.cpus_per_task, max_retries=a.max_retries, retry_exceptions=True)
    t0 = time.monotonic()
    if a.force and (Path(out) / "stages").is_dir():
        # --force: the stage marks go first (not the run's identity,
        # stages/run.json), so every stage recomputes while a retried task
        # still resumes from what its first attempt finished.
        for p in (Path(out) / "stages").iterdir():
            if p.is_dir():
                shutil.rmtree(p)
            elif p.name != "run.json":
                p.unlink()
    pending = {task.remote(binary, dataset, out, i, a.shards, threads, a.extra): i for i in range(a.shards)}
    results, failed = [], []
    print(f"{a.shards} shards of {a.dataset} submitted to the Ray cluster ({ray.cluster_resources().get('CPU', 0):g} CPUs)",
          flush=True)
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        i = pending.pop(ready[0])
        try:
            r = ray.get(ready[0])
        except Exception as e:  # the task failed after its retries
            failed.append((i, e))
            print(f"shard {i}/{a.shards} FAILED after {a.max_retries} retries: {e}", file=sys.stderr, flush=True)
            continue
        results.append(r)
        print(f"[{len(results) + len(failed)}/{a.shards}] shard {r['shard']} done in {r['wall_s']:.1f} s "
              f"(participants {', '.join(r['participants']) or 'none'}; {r['computed']} stages computed, "
              f"{r['skipped']} up to date; peak {r['peak_rss_mb']:.0f} MB)", flush=True)
    wall = time.monotonic() - t0
    results.sort(key=lambda r: int(r["shard"].split("/")[0]))
    if a.summary_json:
        Path(a.summary_json).write_text(json.dumps({"wall_s": wall, "shards": results}, indent=2))
    if failed:
        for i, _ in failed:
            print(f"rerun it: {binary} run {dataset} --shard {i}/{a.shards} --out {out}", file=sys.stderr)
        return 1
    computed = sum(r["computed"] for r in results)
    report_index = Path(out) / "report" / "index.html"
    if computed == 0 and report_newer_than_stages(out, report_index):
        print(f"nothing to do: every shard was up to date ({wall:.1f} s); report: {report_index}")
        rc = 3 if any(r["rc"] == 3 for r in results) else 0
        return rc
    rep = subprocess.run([binary, "report", out], capture_output=True, text=True)
    if rep.returncode not in (0, 3):
        print(f"coworker report {out} failed ({rep.returncode}): {rep.stderr.strip()}", file=sys.stderr)
        return 1
    print(rep.stdout.strip().splitlines()[0] if rep.stdout.strip() else "")
    print(f"{a.shards} shards in {wall:.1f} s; report: {report_index}")
    return 3 if (rep.returncode == 3 or any(r["rc"] == 3 for r in results)) else 0


if __name__ == "__main__":
    sys.exit(main())
