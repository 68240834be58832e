#!/usr/bin/env python3
"""coworker's planner against CasADi + IPOPT on the same problems, same sitting.

IPOPT gets the problem in its best form: multiple shooting (states as
variables, the Euler dynamics as equality constraints) with the hinges as
slack variables (ipopt_reference.build_ms) - the same optimum as coworker's
single-shooting torque formulation, but smooth.

Reads planner problems dumped by `coworker plan --dump-problems N` (optionally
truncated to a horizon), solves each with IPOPT (exact Hessian, tol 1e-10)
cold from u = 0 and from the recorded warm guess, runs coworker's
`solve_spec` example on the same files (Newton cold and warm, steepest descent
given 1 ms and 30 ms), and prints a table: optimal costs, the relative gap of
each coworker solve to IPOPT's optimum (negative: coworker lower), and times.

usage: bench_planner.py --bin target/release/examples/solve_spec [--horizon 40]
                        [--out results.json] [--fixtures DIR] PROBLEM.json...

--fixtures DIR writes each (truncated) problem with IPOPT's optimum into DIR
as a test fixture (tests/planner_reference.rs reads them).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import casadi as ca

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ipopt_reference import build_ms, initial_ms  # noqa: E402


def truncate(spec, n):
    if spec["n"] < n:
        return None
    s = dict(spec)
    s["n"] = n
    s["worker_mean"] = spec["worker_mean"][:n]
    s["worker_info"] = spec["worker_info"][:n]
    if spec.get("guess"):
        s["guess"] = spec["guess"][:n]
    return s


def ipopt(spec, guess, repeat):
    x, lbx, ubx, g, lbg, ubg, f, _ = build_ms(spec)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10, "ipopt.max_iter": 3000}
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": f, "g": g}, opts)
    u0 = spec["guess"] if (guess and spec.get("guess")) else [[0.0, 0.0]] * spec["n"]
    x0 = initial_ms(spec, u0)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        times.append(time.perf_counter() - t0)
    st = solver.stats()
    return {"cost": float(sol["f"]), "iterations": st["iter_count"], "status": st["return_status"], "median_ms": statistics.median(times) * 1e3}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("problems", nargs="+")
    ap.add_argument("--bin", required=True, help="path to the built solve_spec example")
    ap.add_argument("--horizon", type=int, help="truncate problems to this many steps (skip shorter)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out")
    ap.add_argument("--fixtures")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="bench_planner_")
    items = []
    for path in a.problems:
        with open(path) as f:
            doc = json.load(f)
        spec = doc.get("problem", doc)
        if a.horizon:
            spec = truncate(spec, a.horizon)
            if spec is None:
                continue
        p = os.path.join(tmp, f"p{len(items):04d}.json")
        with open(p, "w") as f:
            json.dump({"problem": spec, "source": path, "t_s": doc.get("t_s")}, f)
        items.append((path, p, spec))
    if not items:
        sys.exit("no problems of that horizon")
    rust = {}
    out = subprocess.run([a.bin, "--repeat", str(max(a.repeat, 20))] + [p for _, p, _ in items], check=True, capture_output=True, text=True).stdout
    for line in out.splitlines():
        r = json.loads(line)
        rust[r["file"]] = r
    rows = []
    for src, p, spec in items:
        cold = ipopt(spec, False, a.repeat)
        warm = ipopt(spec, True, a.repeat) if spec.get("guess") else None
        best = min(cold["cost"], warm["cost"] if warm else cold["cost"])
        r = rust[p]
        # Gaps are against IPOPT from the same start (the same basin, as far as
        # a start decides it); negative: coworker found a lower cost.
        gap = lambda c, ref: (c - ref) / abs(ref)
        ref_w = (warm or cold)["cost"]
        row = {
            "source": src, "n": spec["n"], "ipopt_cold": cold, "ipopt_warm": warm, "optimum": best,
            "newton_cold_gap": gap(r["newton_cold"]["cost"], cold["cost"]), "newton_cold_ms": r["newton_cold"]["median_ms"],
            "newton_warm_gap": gap(r["newton_warm"]["cost"], ref_w) if "newton_warm" in r else None,
            "newton_warm_ms": r["newton_warm"]["median_ms"] if "newton_warm" in r else None,
            "sd_1ms_gap": gap(r["sd_1ms"]["cost"], ref_w), "sd_30ms_gap": gap(r["sd_30ms"]["cost"], ref_w),
            "rust": r,
        }
        rows.append(row)
        if a.fixtures:
            os.makedirs(a.fixtures, exist_ok=True)
            name = os.path.basename(src).replace(".json", "") + f"_n{spec['n']}.json"
            parent = os.path.basename(os.path.dirname(src))
            with open(os.path.join(a.fixtures, f"{parent}_{name}"), "w") as f:
                json.dump({"problem": spec, "ipopt_optimum": best, "ipopt_cold": cold, "ipopt_warm": warm, "source": src}, f)
    hdr = f"{'problem':40} {'N':>3} {'J IPOPT warm':>12} {'ipopt ms':>9} {'it':>4} {'newton cold gap':>15} {'ms':>7} {'warm gap':>10} {'ms':>7} {'SD 1ms gap':>10} {'SD 30ms gap':>11}"
    print(hdr)
    for r in rows:
        ic = r["ipopt_warm"] or r["ipopt_cold"]
        wg = f"{r['newton_warm_gap']:10.1e}" if r["newton_warm_gap"] is not None else f"{'':>10}"
        wm = f"{r['newton_warm_ms']:7.3f}" if r["newton_warm_ms"] is not None else f"{'':>7}"
        print(f"{os.path.basename(r['source'])[-40:]:40} {r['n']:3d} {ic['cost']:12.6f} {ic['median_ms']:9.2f} {ic['iterations']:4d} {r['newton_cold_gap']:15.1e} {r['newton_cold_ms']:7.3f} {wg} {wm} {r['sd_1ms_gap']:10.1e} {r['sd_30ms_gap']:11.1e}")
    med = lambda k: statistics.median([r[k] for r in rows if r[k] is not None]) if any(r[k] is not None for r in rows) else None
    summary = {
        "problems": len(rows),
        "median_newton_cold_ms": med("newton_cold_ms"),
        "median_newton_warm_ms": med("newton_warm_ms"),
        "median_ipopt_cold_ms": statistics.median(r["ipopt_cold"]["median_ms"] for r in rows),
        "median_ipopt_warm_ms": statistics.median(r["ipopt_warm"]["median_ms"] for r in rows if r["ipopt_warm"]) if any(r["ipopt_warm"] for r in rows) else None,
        "max_newton_cold_gap": max(r["newton_cold_gap"] for r in rows),
        "newton_cold_within_1e-4": sum(r["newton_cold_gap"] <= 1e-4 for r in rows),
        "newton_warm_within_1e-4": sum(r["newton_warm_gap"] is not None and r["newton_warm_gap"] <= 1e-4 for r in rows),
        "max_newton_warm_gap": max((r["newton_warm_gap"] for r in rows if r["newton_warm_gap"] is not None), default=None),
        "median_sd_1ms_gap": med("sd_1ms_gap"),
        "median_sd_30ms_gap": med("sd_30ms_gap"),
    }
    print(json.dumps(summary, indent=1))
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"summary": summary, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
