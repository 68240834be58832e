#!/usr/bin/env python3
"""Times scikit-learn's GaussianMixture batch fit on the samples coworker's
`cargo bench --bench predict` writes (target/bench-data/em-samples.csv), with
M = 20 full-covariance components, max_iter 100, tol 1e-3 (sklearn's defaults),
k-means initialisation; best of N wall times. Prints a text and a JSON line."""
import argparse, json, time
import numpy as np
from sklearn.mixture import GaussianMixture
import sklearn

ap = argparse.ArgumentParser()
ap.add_argument("csv", nargs="?", default="target/bench-data/em-samples.csv")
ap.add_argument("--components", type=int, default=20)
ap.add_argument("--repeat", type=int, default=3)
a = ap.parse_args()
x = np.loadtxt(a.csv, delimiter=",")
times, iters = [], []
for r in range(a.repeat):
    g = GaussianMixture(a.components, covariance_type="full", max_iter=100, tol=1e-3, reg_covar=1e-6, random_state=r)
    t = time.perf_counter()
    g.fit(x)
    times.append(time.perf_counter() - t)
    iters.append(int(g.n_iter_))
print(f"sklearn {sklearn.__version__}: {x.shape[0]} x {x.shape[1]} samples, M={a.components}: best {min(times):.4f} s (iterations {iters})")
print(json.dumps({"tool": "sklearn", "version": sklearn.__version__, "samples": x.shape[0], "dim": x.shape[1], "components": a.components, "best_s": min(times), "times_s": times, "n_iter": iters}))
