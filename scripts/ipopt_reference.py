#!/usr/bin/env python3
"""The planner's problem (coworker src/plan/mod.rs docs) in CasADi, solved by IPOPT.

An independent reference for coworker's solvers: reads a coworker ProblemSpec
JSON (written by `coworker plan --dump-problem` or the tests), builds the same
discretised cost (eq. 26-31 under the Euler dynamics of eq. 36, the potential
bounded as 1/max(D_M, d_min)) with the torques as decision variables, solves
it with IPOPT (exact Hessian by CasADi's AD) from u = 0 (or a given guess) and
prints JSON: the optimal cost by part, the torques, iterations and wall time.

usage: ipopt_reference.py PROBLEM.json [--repeat K] [--guess U.json] > RESULT.json
"""

import argparse
import json
import sys
import time

import casadi as ca


def build(spec):
    dt, n = spec["dt"], spec["n"]
    a, b, d = spec["inertia"]
    l1, l2 = spec["lengths"]
    bx, by = spec["base"]
    c = spec["cost"]
    r_t = c["r_terminal"]
    r_j = c["r_joint"]
    vmax, amax = c["max_velocity"], c["max_acceleration"]
    w, d_min = c["w"], c["d_min"]

    u = ca.SX.sym("u", 2 * n)

    def accel(q, tau):
        th2, dth1, dth2 = q[1], q[2], q[3]
        c2, s2 = ca.cos(th2), ca.sin(th2)
        m11 = a + 2 * b * c2
        m12 = d + b * c2
        m22 = d
        h = b * s2
        cor1 = -h * (2 * dth1 * dth2 + dth2 * dth2)
        cor2 = h * dth1 * dth1
        r1, r2 = tau[0] - cor1, tau[1] - cor2
        det = m11 * m22 - m12 * m12
        return ca.vertcat((m22 * r1 - m12 * r2) / det, (-m12 * r1 + m11 * r2) / det)

    def point(th, link, along):
        if link == 0:
            return ca.vertcat(bx + along * ca.cos(th[0]), by + along * ca.sin(th[0]))
        e = ca.vertcat(bx + l1 * ca.cos(th[0]), by + l1 * ca.sin(th[0]))
        return e + along * ca.vertcat(ca.cos(th[0] + th[1]), ca.sin(th[0] + th[1]))

    def hinge(v, m):
        return ca.fmax(ca.fabs(v) - m, 0) ** 2

    parts = {"terminal": 0, "velocity": 0, "acceleration": 0, "potential": 0}
    q = ca.DM(spec["q0"])
    for k in range(n):
        tau = u[2 * k : 2 * k + 2]
        acc = accel(q, tau)
        for j in range(2):
            parts["acceleration"] += 0.5 * r_j[j] * hinge(acc[j], amax[j])
        q = q + dt * ca.vertcat(q[2], q[3], acc[0], acc[1])
        # State terms of step k + 1.
        for j in range(2):
            parts["velocity"] += 0.5 * r_j[j] * hinge(q[2 + j], vmax[j])
        if w > 0:
            mu = spec["worker_mean"][k]
            info = spec["worker_info"][k]
            for link, along in spec["points"]:
                p = point(q[0:2], link, along)
                ex, ey = p[0] - mu[0], p[1] - mu[1]
                d2 = info[0] * ex * ex + (info[1] + info[2]) * ex * ey + info[3] * ey * ey
                parts["potential"] += w / ca.fmax(ca.sqrt(d2), d_min)
    th, dth = q[0:2], q[2:4]
    pe = point(th, 1, l2)
    s12, c12 = ca.sin(th[0] + th[1]), ca.cos(th[0] + th[1])
    s1, c1 = ca.sin(th[0]), ca.cos(th[0])
    vx = (-l1 * s1 - l2 * s12) * dth[0] - l2 * s12 * dth[1]
    vy = (l1 * c1 + l2 * c12) * dth[0] + l2 * c12 * dth[1]
    e = [pe[0] - spec["target"][0], pe[1] - spec["target"][1], vx, vy]
    parts["terminal"] = 0.5 * sum(r_t[i] * e[i] * e[i] for i in range(4))
    total = parts["terminal"] + parts["velocity"] + parts["acceleration"] + parts["potential"]
    return u, total, parts


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("problem")
    ap.add_argument("--repeat", type=int, default=3, help="solves to time (best is reported)")
    ap.add_argument("--guess", help="JSON list of [u1, u2] per step")
    args = ap.parse_args()
    with open(args.problem) as f:
        spec = json.load(f)
    u, total, parts = build(spec)
    parts_fn = ca.Function("parts", [u], [parts[k] for k in ("terminal", "velocity", "acceleration", "potential")])
    opts = {
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.tol": 1e-10,
        "ipopt.acceptable_tol": 1e-10,
        "ipopt.max_iter": 3000,
    }
    solver = ca.nlpsol("s", "ipopt", {"x": u, "f": total}, opts)
    x0 = [0.0] * (2 * spec["n"])
    if args.guess:
        with open(args.guess) as f:
            x0 = [v for pair in json.load(f) for v in pair]
    best = None
    for _ in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        sol = solver(x0=x0)
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    stats = solver.stats()
    uo = [float(v) for v in sol["x"].full().ravel()]
    tp = [float(v) for v in parts_fn(sol["x"])]
    json.dump(
        {
            "solver": "casadi " + ca.__version__ + " + ipopt",
            "status": stats["return_status"],
            "iterations": stats["iter_count"],
            "wall_s": best,
            "cost": float(sol["f"]),
            "parts": dict(zip(("terminal", "velocity", "acceleration", "potential"), tp)),
            "u": [[uo[2 * k], uo[2 * k + 1]] for k in range(spec["n"])],
        },
        sys.stdout,
    )
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
