#!/usr/bin/env python3
"""The planner's problem (coworker src/plan/mod.rs docs) in CasADi, solved by IPOPT.

An independent reference for coworker's solvers: reads a coworker ProblemSpec
JSON (written by `coworker plan --dump-problem` or the tests), builds the same
discretised cost (eq. 26-31 under the Euler dynamics of eq. 36, the potential
bounded as 1/max(D_M, d_min)) with the torques as decision variables, solves
it with IPOPT (exact Hessian by CasADi's AD) from u = 0 (or a given guess) and
prints JSON: the optimal cost by part, the torques, iterations and wall time.

By default the problem goes to IPOPT as multiple shooting with slack
variables for the hinges (build_ms: the same optimum, smooth); --single gives
it coworker's own single-shooting torque form with fmax hinges, on which
IPOPT needs hundreds of iterations or fails.

usage: ipopt_reference.py PROBLEM.json [--repeat K] [--guess] [--single] > RESULT.json
"""

import argparse
import json
import sys
import time

import casadi as ca


def accel(spec, q, tau):
    """M(theta)^-1 (tau - C(theta, dtheta)) of the two-link arm (eq. 44)."""
    a, b, d = spec["inertia"]
    th2, dth1, dth2 = q[1], q[2], q[3]
    c2, s2 = ca.cos(th2), ca.sin(th2)
    m11, m12, m22 = a + 2 * b * c2, d + b * c2, d
    h = b * s2
    r1 = tau[0] + h * (2 * dth1 * dth2 + dth2 * dth2)
    r2 = tau[1] - h * dth1 * dth1
    det = m11 * m22 - m12 * m12
    return ca.vertcat((m22 * r1 - m12 * r2) / det, (-m12 * r1 + m11 * r2) / det)


def point(spec, th, link, along):
    """A point `along` metres down link 0 or 1."""
    l1 = spec["lengths"][0]
    bx, by = spec["base"]
    if link == 0:
        return ca.vertcat(bx + along * ca.cos(th[0]), by + along * ca.sin(th[0]))
    e = ca.vertcat(bx + l1 * ca.cos(th[0]), by + l1 * ca.sin(th[0]))
    return e + along * ca.vertcat(ca.cos(th[0] + th[1]), ca.sin(th[0] + th[1]))


def potential(spec, k, q):
    """w sum_points 1 / max(D_M, d_min) against the worker k + 1 steps ahead."""
    c = spec["cost"]
    if c["w"] <= 0:
        return 0
    mu, info = spec["worker_mean"][k], spec["worker_info"][k]
    v = 0
    for link, along in spec["points"]:
        p = point(spec, q[0:2], link, along)
        ex, ey = p[0] - mu[0], p[1] - mu[1]
        d2 = info[0] * ex * ex + (info[1] + info[2]) * ex * ey + info[3] * ey * ey
        v += c["w"] / ca.fmax(ca.sqrt(d2), c["d_min"])
    return v


def terminal(spec, q):
    """phi: 1/2 (K(q) - x_target)^T R (K(q) - x_target), end point and velocity."""
    l1, l2 = spec["lengths"]
    r_t = spec["cost"]["r_terminal"]
    th, dth = q[0:2], q[2:4]
    pe = point(spec, th, 1, l2)
    s12, c12 = ca.sin(th[0] + th[1]), ca.cos(th[0] + th[1])
    s1, c1 = ca.sin(th[0]), ca.cos(th[0])
    vx = (-l1 * s1 - l2 * s12) * dth[0] - l2 * s12 * dth[1]
    vy = (l1 * c1 + l2 * c12) * dth[0] + l2 * c12 * dth[1]
    e = [pe[0] - spec["target"][0], pe[1] - spec["target"][1], vx, vy]
    return 0.5 * sum(r_t[i] * e[i] * e[i] for i in range(4))


def build(spec):
    """Single shooting in the torques, hinges as fmax (coworker's own form)."""
    dt, n = spec["dt"], spec["n"]
    c = spec["cost"]
    r_j = c["r_joint"]
    vmax, amax = c["max_velocity"], c["max_acceleration"]
    lim = c.get("joint_limits")
    u = ca.SX.sym("u", 2 * n)

    def hinge(v, m):
        return ca.fmax(ca.fabs(v) - m, 0) ** 2

    parts = {"terminal": 0, "velocity": 0, "acceleration": 0, "potential": 0, "joint_limit": 0}
    q = ca.DM(spec["q0"])
    for k in range(n):
        acc = accel(spec, q, u[2 * k : 2 * k + 2])
        for j in range(2):
            parts["acceleration"] += 0.5 * r_j[j] * hinge(acc[j], amax[j])
        q = q + dt * ca.vertcat(q[2], q[3], acc[0], acc[1])
        # State terms of step k + 1.
        for j in range(2):
            parts["velocity"] += 0.5 * r_j[j] * hinge(q[2 + j], vmax[j])
            if lim:
                e = ca.fmax(q[j] - lim[1][j], 0) + ca.fmax(lim[0][j] - q[j], 0)
                parts["joint_limit"] += 0.5 * r_j[j] * e * e
        parts["potential"] += potential(spec, k, q)
    parts["terminal"] = terminal(spec, q)
    total = sum(parts.values())
    return u, total, parts


def build_ms(spec):
    """Multiple shooting with slacks: the same optimum, smooth for IPOPT.

    Variables: torques u_k, states x_1..x_N (dynamics as equality
    constraints), and slacks s >= 0 with s >= +-v - m for every hinge
    (0.5 r max(|v| - m, 0)^2 = min over such s of 0.5 r s^2).
    Returns (x, lbx, ubx, g, lbg, ubg, f, parts) for nlpsol.
    """
    dt, n = spec["dt"], spec["n"]
    c = spec["cost"]
    r_j = c["r_joint"]
    vmax, amax = c["max_velocity"], c["max_acceleration"]
    U = ca.SX.sym("u", 2, n)
    X = ca.SX.sym("x", 4, n)  # x_1..x_N
    SA = ca.SX.sym("sa", 2, n)
    SV = ca.SX.sym("sv", 2, n)
    SP = ca.SX.sym("sp", 2, n)
    lim = c.get("joint_limits")
    g, lbg, ubg = [], [], []
    parts = {"terminal": 0, "velocity": 0, "acceleration": 0, "potential": 0, "joint_limit": 0}
    q = ca.DM(spec["q0"])
    for k in range(n):
        acc = accel(spec, q, U[:, k])
        nxt = q + dt * ca.vertcat(q[2], q[3], acc[0], acc[1])
        g.append(X[:, k] - nxt)
        lbg += [0] * 4
        ubg += [0] * 4
        for j in range(2):
            g += [SA[j, k] - acc[j], SA[j, k] + acc[j]]
            lbg += [-amax[j]] * 2
            ubg += [ca.inf] * 2
            parts["acceleration"] += 0.5 * r_j[j] * SA[j, k] ** 2
        q = X[:, k]
        for j in range(2):
            g += [SV[j, k] - q[2 + j], SV[j, k] + q[2 + j]]
            lbg += [-vmax[j]] * 2
            ubg += [ca.inf] * 2
            parts["velocity"] += 0.5 * r_j[j] * SV[j, k] ** 2
            if lim:
                g += [SP[j, k] - q[j], SP[j, k] + q[j]]
                lbg += [-lim[1][j], lim[0][j]]
                ubg += [ca.inf] * 2
                parts["joint_limit"] += 0.5 * r_j[j] * SP[j, k] ** 2
        parts["potential"] += potential(spec, k, q)
    parts["terminal"] = terminal(spec, q)
    f = sum(parts.values())
    x = ca.vertcat(ca.vec(U), ca.vec(X), ca.vec(SA), ca.vec(SV), ca.vec(SP))
    nu, nx = 2 * n, 4 * n
    lbx = [-ca.inf] * (nu + nx) + [0.0] * (6 * n)
    ubx = [ca.inf] * (nu + nx + 6 * n)
    return x, lbx, ubx, ca.vertcat(*g), lbg, ubg, f, parts


def initial_ms(spec, u_guess):
    """Initial point for build_ms: states rolled out from the torque guess."""
    import math

    dt, n = spec["dt"], spec["n"]
    a_, b_, d_ = spec["inertia"]
    c = spec["cost"]
    q = list(spec["q0"])
    xs, sa, sv, sp = [], [], [], []
    lim = c.get("joint_limits")
    for k in range(n):
        tau = u_guess[k]
        c2, s2 = math.cos(q[1]), math.sin(q[1])
        m11, m12, m22 = a_ + 2 * b_ * c2, d_ + b_ * c2, d_
        h = b_ * s2
        r1 = tau[0] + h * (2 * q[2] * q[3] + q[3] * q[3])
        r2 = tau[1] - h * q[2] * q[2]
        det = m11 * m22 - m12 * m12
        acc = [(m22 * r1 - m12 * r2) / det, (-m12 * r1 + m11 * r2) / det]
        q = [q[0] + dt * q[2], q[1] + dt * q[3], q[2] + dt * acc[0], q[3] + dt * acc[1]]
        xs.append(q)
        sa.append([max(abs(acc[j]) - c["max_acceleration"][j], 0.0) for j in range(2)])
        sv.append([max(abs(q[2 + j]) - c["max_velocity"][j], 0.0) for j in range(2)])
        sp.append([max(q[j] - lim[1][j], lim[0][j] - q[j], 0.0) if lim else 0.0 for j in range(2)])
    flat = lambda rows: [v for r in rows for v in r]
    return flat(u_guess) + flat(xs) + flat(sa) + flat(sv) + flat(sp)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("problem")
    ap.add_argument("--repeat", type=int, default=3, help="solves to time (best is reported)")
    ap.add_argument("--guess", action="store_true", help="start from the problem's recorded guess")
    ap.add_argument("--single", action="store_true", help="single shooting with fmax hinges (coworker's own form; IPOPT struggles with it)")
    args = ap.parse_args()
    with open(args.problem) as f:
        doc = json.load(f)
    spec = doc.get("problem", doc)
    u_guess = spec["guess"] if (args.guess and spec.get("guess")) else [[0.0, 0.0]] * spec["n"]
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10, "ipopt.max_iter": 3000}
    names = ("terminal", "velocity", "acceleration", "potential", "joint_limit")
    if args.single:
        x, total, parts = build(spec)
        solver = ca.nlpsol("s", "ipopt", {"x": x, "f": total}, opts)
        kw = {"x0": [v for p in u_guess for v in p]}
    else:
        x, lbx, ubx, g, lbg, ubg, total, parts = build_ms(spec)
        solver = ca.nlpsol("s", "ipopt", {"x": x, "f": total, "g": g}, opts)
        kw = {"x0": initial_ms(spec, u_guess), "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
    parts_fn = ca.Function("parts", [x], [parts[k] for k in names])
    best = None
    for _ in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        sol = solver(**kw)
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    stats = solver.stats()
    xo = [float(v) for v in sol["x"].full().ravel()]
    n = spec["n"]
    json.dump(
        {
            "solver": "casadi " + ca.__version__ + " + ipopt",
            "formulation": "single" if args.single else "multiple-shooting-slacks",
            "status": stats["return_status"],
            "iterations": stats["iter_count"],
            "wall_s": best,
            "cost": float(sol["f"]),
            "parts": dict(zip(names, [float(v) for v in parts_fn(sol["x"])])),
            "u": [[xo[2 * k], xo[2 * k + 1]] for k in range(n)],
        },
        sys.stdout,
    )
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
