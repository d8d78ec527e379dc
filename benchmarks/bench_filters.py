"""Cost of the estimators (issue 4), one run on the same data: ms per image step of the
square-root filter, the EKF and the oracle smoother; the filter's cost against window size
(5, 10, 15, 20, 30) and features per image (50, 100, 200, 400); and what the hand-written
structured steps save against their generic counterparts (measured in the same run).

    python benchmarks/bench_filters.py [--duration 20]

Writes docs/results/bench_filters.md.
"""
from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np
import scipy.linalg as sla

from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
from rvio2_gtsam.sim.simulate import SimConfig, simulate
from rvio2_gtsam.studies.report import write_report

ROOT = Path(__file__).resolve().parents[1]


def timed(est, ds, **kw):
    t0 = time.perf_counter()
    res = run_estimator(est, ds, model_for(ds), init="groundtruth", **kw)
    return res, time.perf_counter() - t0


def micro(n=120, m=9, w=6, reps=2000) -> list[str]:
    """Structured composition / covariance vs the generic matrix products, same inputs."""
    rng = np.random.default_rng(0)
    R = np.triu(rng.normal(size=(n, n))) + 10 * np.eye(n)
    G, W = np.arange(9), np.arange(n - 15, n - 9)
    V = np.eye(n)
    V[np.ix_(G, G)] = np.linalg.qr(rng.normal(size=(9, 9)))[0]
    V[np.ix_(G, W)] = rng.normal(size=(9, w))

    def structured():
        R2 = R.copy()
        RG = R2[:, G] @ V[np.ix_(G, G)].T
        R2[:, W] -= RG @ V[np.ix_(G, W)]
        R2[:, G] = RG
        return R2

    def generic():
        return R @ np.linalg.inv(V)

    assert np.allclose(structured(), generic())
    cols = np.arange(6)

    def cov_structured():
        E = np.zeros((n, len(cols)))
        E[cols, np.arange(len(cols))] = 1
        Y = sla.solve_triangular(R, E, trans="T")
        return Y.T @ Y

    def cov_generic():
        return np.linalg.inv(R.T @ R)[np.ix_(cols, cols)]

    assert np.allclose(cov_structured(), cov_generic())
    out = []
    for name, a, b in (("composition R V⁻¹ (Lemma 1, eq. 49)", structured, generic),
                       ("marginal covariance of 6 columns", cov_structured, cov_generic)):
        t0 = time.perf_counter()
        for _ in range(reps):
            a()
        ta = (time.perf_counter() - t0) / reps
        t0 = time.perf_counter()
        for _ in range(reps):
            b()
        tb = (time.perf_counter() - t0) / reps
        out.append(f"| {name} | {1e6 * ta:.0f} µs | {1e6 * tb:.0f} µs | {tb / ta:.1f}× |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "bench_filters.md")
    args = ap.parse_args()
    period = 50.0
    sim = simulate(SimConfig(duration=args.duration, seed=0, features=200))
    ds = sim.dataset
    cases = (("smoother", {}), ("filter", {}), ("filter", {"dtype": np.float32}), ("filter", {"iterations": 2}),
             ("ekf", {}))
    timings = []
    for est, kw in cases:
        res, _ = timed(est, ds, **kw)
        name = est + "".join(f" float32" if k == "dtype" else f" ({v} it.)" for k, v in kw.items())
        timings.append((name, res.ms_per_step, ate_against_groundtruth(res, ds).rmse_m))
        print(timings[-1], flush=True)
    smoother_ms = timings[0][1]
    rows = ["| estimator | ms/step | fraction of the 50 ms image period (< 1: faster than real time) | "
            "speed-up against the smoother | ATE m |", "|---|---:|---:|---:|---:|"]
    for name, ms, a in timings:
        rows.append(f"| {name} | {ms:.1f} | {ms / period:.2f} | {smoother_ms / ms:.1f}× | {a:.4f} |")
    win = ["| window | ms/step |", "|---:|---:|"]
    for w in (5, 10, 15, 20, 30):
        res, _ = timed("filter", ds, window=w)
        win.append(f"| {w} | {res.ms_per_step:.1f} |")
        print(win[-1], flush=True)
    feat = ["| features per image | ms/step | fraction of the image period |", "|---:|---:|---:|"]
    for nf in (50, 100, 200, 400):
        d = simulate(SimConfig(duration=args.duration, seed=0, features=nf)).dataset
        res, _ = timed("filter", d)
        feat.append(f"| {nf} | {res.ms_per_step:.1f} | {res.ms_per_step / period:.2f} |")
        print(feat[-1], flush=True)
    lines = ["# Filters: cost per step", "",
             f"`python benchmarks/bench_filters.py --duration {args.duration:g}` on {platform.machine()}, "
             f"Python {platform.python_version()}, one BLAS thread; simulated `handheld`, {args.duration:g} s.", "",
             "## The three estimators, 200 features per image, window 15", "", *rows, "",
             "## Square-root filter against window size (200 features)", "", *win, "",
             "## Square-root filter against features per image (window 15)", "", *feat, "",
             "## Hand-written structured steps against the generic product (n = 120 columns)", "",
             "| step | structured | generic | saving |", "|---|---:|---:|---:|", *micro(), ""]
    write_report(args.out, lines)


if __name__ == "__main__":
    main()
