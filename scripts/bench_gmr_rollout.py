#!/usr/bin/env python3
"""Time a 70-step open-loop GMR rollout: the `gmr` package vs precomputed numpy.

The model is a random Gaussian mixture of M = 20 components over the 8-D joint
vector [x_{t-1}, x_{t-2}, x_{t-3}, x_t] (d = 4 positions of 2-D), built as in
tests/fixtures/gmr/make_gmr_fixture.py (numpy default_rng(SEED): priors
uniform [0.2, 1] normalised, means uniform [-1, 1], covariances A A^T + 0.05 I
with A uniform [-0.5, 0.5]; then one start history uniform [-1, 1]).

Each step predicts the conditional mean (sum_k w_k mu'_k) and total covariance
(sum_k w_k (Sigma'_k + (mu'_k - mu)(mu'_k - mu)^T)) given the 6-D history, then
shifts the history (x_{t-1} <- predicted mean).

(a) gmr: `GMM.condition(range(6), h)` every step (gmr rebuilds each
    component's MVN, pseudo-inverts Sigma_hh and factors it per call).
(b) numpy, precomputed once per model: per component A_k = Sigma_ch
    Sigma_hh^-1, b_k = mu_c - A_k mu_h, Sigma'_k = Sigma_cc - A_k Sigma_hc,
    L_k^-1 (inverse Cholesky factor of Sigma_hh) and the log normaliser
    log pi_k - 0.5 log det(2 pi Sigma_hh). Per step only the responsibilities
    and the weighted sums, each as one stacked matrix-vector product.

Prints microseconds per 70-step rollout (best of --repeats after --warmup
runs) for each, then one JSON line.

Usage (from the repository root):

    .venv/bin/python scripts/bench_gmr_rollout.py [--components 20] [--repeats 20]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numpy as np

import gmr

DIM = 2  # position dimension
D = 4  # positions per joint vector
NH = (D - 1) * DIM  # history dims (6)
NF = D * DIM  # joint dims (8)
NO = NF - NH  # output dims (2)


def make_mixture(rng: np.random.Generator, m: int):
    priors = rng.uniform(0.2, 1.0, size=m)
    priors = priors / priors.sum()
    means = rng.uniform(-1.0, 1.0, size=(m, NF))
    covs = np.empty((m, NF, NF))
    for k in range(m):
        a = rng.uniform(-0.5, 0.5, size=(NF, NF))
        covs[k] = a @ a.T + 0.05 * np.eye(NF)
    return priors, means, covs


def moments(weights, means, covs):
    mu = weights @ means
    diff = means - mu
    cov = np.einsum("k,kij->ij", weights, covs) + (weights[:, None] * diff).T @ diff
    return mu, cov


def rollout_gmr(model: gmr.GMM, h0: np.ndarray, steps: int):
    idx = list(range(NH))
    h = h0.copy()
    out_mu = np.empty((steps, NO))
    out_cov = np.empty((steps, NO, NO))
    for t in range(steps):
        cond = model.condition(idx, h)
        mu, cov = moments(cond.priors, cond.means, cond.covariances)
        out_mu[t] = mu
        out_cov[t] = cov
        h = np.concatenate([mu, h[: NH - DIM]])
    return out_mu, out_cov


class Precomputed:
    """Per-model constants; `predict` does only the per-step work."""

    def __init__(self, priors, means, covs):
        m = len(priors)
        mu_h, mu_c = means[:, :NH], means[:, NH:]
        s_hh = covs[:, :NH, :NH]
        s_ch = covs[:, NH:, :NH]
        s_cc = covs[:, NH:, NH:]
        lo = np.linalg.cholesky(s_hh)  # (m, 6, 6)
        linv = np.linalg.inv(lo)
        a = s_ch @ np.linalg.inv(s_hh)  # Sigma_ch Sigma_hh^-1, (m, 2, 6)
        logdet = 2.0 * np.log(np.diagonal(lo, axis1=1, axis2=2)).sum(axis=1)
        self.m = m
        # z_k = L_k^-1 (h - mu_h,k) = Linv_stack @ h - Linv_k mu_h,k
        self.linv = linv.reshape(m * NH, NH)
        self.linv_mu = np.einsum("kij,kj->ki", linv, mu_h).reshape(m * NH)
        self.logc = np.log(priors) - 0.5 * (NH * np.log(2 * np.pi) + logdet)
        # mu'_k = A_k h + b_k
        self.a = a.reshape(m * NO, NH)
        self.b = (mu_c - np.einsum("kij,kj->ki", a, mu_h)).reshape(m * NO)
        self.scond = s_cc - a @ np.transpose(s_ch, (0, 2, 1))  # (m, 2, 2)
        self.scond_flat = self.scond.reshape(m, NO * NO)

    def predict(self, h):
        z = (self.linv @ h - self.linv_mu).reshape(self.m, NH)
        logw = self.logc - 0.5 * np.einsum("ki,ki->k", z, z)
        w = np.exp(logw - logw.max())
        w /= w.sum()
        cm = (self.a @ h + self.b).reshape(self.m, NO)
        mu = w @ cm
        diff = cm - mu
        cov = (w @ self.scond_flat).reshape(NO, NO) + (w[:, None] * diff).T @ diff
        return mu, cov


def rollout_numpy(pre: Precomputed, h0: np.ndarray, steps: int):
    h = h0.copy()
    out_mu = np.empty((steps, NO))
    out_cov = np.empty((steps, NO, NO))
    for t in range(steps):
        mu, cov = pre.predict(h)
        out_mu[t] = mu
        out_cov[t] = cov
        h = np.concatenate([mu, h[: NH - DIM]])
    return out_mu, out_cov


def best_time(fn, warmup: int, repeats: int) -> float:
    for _ in range(warmup):
        fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--components", type=int, default=20)
    ap.add_argument("--steps", type=int, default=70)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--seed", type=int, default=42)
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    priors, means, covs = make_mixture(rng, args.components)
    h0 = rng.uniform(-1.0, 1.0, size=NH)

    model = gmr.GMM(
        n_components=args.components, priors=priors, means=means, covariances=covs
    )
    pre = Precomputed(priors, means, covs)

    # Correctness first: per step on the same history (tight), and the two
    # independent rollouts end to end (rounding compounds, so looser).
    g_mu, g_cov = rollout_gmr(model, h0, args.steps)
    n_mu, n_cov = rollout_numpy(pre, h0, args.steps)
    step_diff = 0.0
    h = h0.copy()
    for t in range(args.steps):
        cond = model.condition(list(range(NH)), h)
        mu, cov = moments(cond.priors, cond.means, cond.covariances)
        pmu, pcov = pre.predict(h)
        step_diff = max(step_diff, np.abs(mu - pmu).max(), np.abs(cov - pcov).max())
        h = np.concatenate([mu, h[: NH - DIM]])
    e2e_diff = float(max(np.abs(g_mu - n_mu).max(), np.abs(g_cov - n_cov).max()))
    if not step_diff <= 1e-12:
        raise SystemExit(f"per-step gmr vs numpy differ by {step_diff:.3e}")
    if not e2e_diff <= 1e-6:
        raise SystemExit(f"rollout gmr vs numpy differ by {e2e_diff:.3e}")

    t_gmr = best_time(lambda: rollout_gmr(model, h0, args.steps), args.warmup, args.repeats)
    t_np = best_time(lambda: rollout_numpy(pre, h0, args.steps), args.warmup, args.repeats)

    us_gmr = t_gmr * 1e6
    us_np = t_np * 1e6
    print(f"M={args.components} d={D} steps={args.steps} best of {args.repeats} "
          f"(after {args.warmup} warm-up)")
    print(f"max |gmr - numpy|: per step {step_diff:.3e}, end-to-end rollout {e2e_diff:.3e}")
    print(f"(a) gmr {gmr.__version__} condition() per step: {us_gmr:12.1f} us / rollout"
          f" ({us_gmr / args.steps:.1f} us / step)")
    print(f"(b) precomputed numpy {np.__version__}:      {us_np:12.1f} us / rollout"
          f" ({us_np / args.steps:.1f} us / step)")
    print(f"speed-up (a)/(b): {us_gmr / us_np:.1f}x")
    print(json.dumps({
        "bench": "gmr_rollout",
        "components": args.components,
        "d": D,
        "steps": args.steps,
        "repeats": args.repeats,
        "gmr_version": gmr.__version__,
        "numpy_version": np.__version__,
        "python": platform.python_version(),
        "gmr_us_per_rollout": round(us_gmr, 1),
        "numpy_precomputed_us_per_rollout": round(us_np, 1),
        "max_abs_diff_per_step": step_diff,
        "max_abs_diff_rollout": e2e_diff,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
