#!/usr/bin/env python3
"""Independent reference for tests/citr.rs: scikit-learn's GaussianMixture as
the trajectory GMR on the CITR point-to-point clips.

Learns clips 01-03 of all 8 tracked persons in one batch (full covariances,
ridge 4e-4 m^2 as the cell's), predicts every 5th anchor of the 8 clip-04
tracks with a mean-feedback rollout (Alg. 1) and prints ADE@1 s and ADE@2 s
next to constant velocity. Its own linear resampling to 33.3 Hz; d = 4.

    .venv/bin/python scripts/citr_sklearn.py [../shared/data/citr-p2p-uni]
"""
import sys

import numpy as np
from sklearn.mixture import GaussianMixture

ROOT = sys.argv[1] if len(sys.argv) > 1 else "../shared/data/citr-p2p-uni"
DT, D, T = 0.03, 4, 66


def load(c, p):
    a = np.genfromtxt(f"{ROOT}/unidirection_no_vehicle_{c:02d}/p{p}.csv",
                      delimiter=",", skip_header=1, usecols=(0, 2, 3))
    t = a[:, 0] / 29.97
    t = t - t[0]
    g = np.arange(0, t[-1], DT)
    return np.stack([np.interp(g, t, a[:, 1]), np.interp(g, t, a[:, 2])], 1)


def windows(x):
    return np.stack([x[i:len(x) - D + 1 + i] for i in range(D)], 1).reshape(len(x) - D + 1, -1)


def conditional_mean(g, h):
    n = h.size
    logw, means = [], []
    for k in range(g.n_components):
        mu, s = g.means_[k], g.covariances_[k]
        diff = h - mu[:n]
        sol = np.linalg.solve(s[:n, :n], diff)
        logw.append(-0.5 * diff @ sol - 0.5 * np.linalg.slogdet(s[:n, :n])[1] + np.log(g.weights_[k]))
        means.append(mu[n:] + s[n:, :n] @ sol)
    w = np.exp(np.array(logw) - max(logw))
    return (w[:, None] * np.array(means)).sum(0) / w.sum()


def rollout(g, hist):
    h, out = list(hist), []
    for _ in range(T):
        x = conditional_mean(g, np.concatenate(h[-(D - 1):]))
        out.append(x)
        h.append(x)
    return np.array(out)


def ade(tests, predict, stride=5):
    e1, e2 = [], []
    for x in tests:
        for t in range(D, len(x) - T, stride):
            err = np.linalg.norm(predict(x[:t + 1]) - x[t + 1:t + 1 + T], axis=1)
            e1.append(err[:33].mean())
            e2.append(err.mean())
    return np.mean(e1), np.mean(e2)


def main():
    learn = [load(c, p) for c in (1, 2, 3) for p in range(1, 9)]
    tests = [load(4, p) for p in range(1, 9)]
    print(f"{len(learn)} learning tracks, {sum(len(x) for x in learn)} samples; {len(tests)} test tracks")
    print("| method | ADE@1s | ADE@2s |")
    cv = ade(tests, lambda h: h[-1] + (h[-1] - h[-2]) * np.arange(1, T + 1)[:, None])
    print(f"| constant velocity | {cv[0]:.3f} | {cv[1]:.3f} |")
    z = np.concatenate([windows(x) for x in learn])
    for m in (6, 12):
        g = GaussianMixture(m, covariance_type="full", reg_covar=4e-4, random_state=0, max_iter=500).fit(z)
        r = ade(tests, lambda h: rollout(g, h[-(D - 1):]))
        print(f"| sklearn GMM {m} units | {r[0]:.3f} | {r[1]:.3f} |")


if __name__ == "__main__":
    main()
