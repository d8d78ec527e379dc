"""float32 study: the square-root filter and the covariance EKF with their linear algebra
(square-root information / covariance, QR, updates, marginalization) in float32 against the same
filter in float64, on the same simulated ``handheld`` runs (60 s by default). The state itself
(rotations, positions) stays float64 in both: only the estimator's matrix algebra changes.

The square-root form squares no matrix (its condition number is that of the Jacobians, the
covariance form's is its square), which is the square-root filter's argument for single
precision on embedded hardware (R-VIO2 §I). Reported: ATE, its relative change against float64,
mean NEES, the smallest eigenvalue the EKF covariance reached, ms/step.

    python benchmarks/float32.py [--runs 3] [--duration 60]

Writes docs/results/float32.md.
"""
from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from rvio2_gtsam.studies.report import write_report

ROOT = Path(__file__).resolve().parents[1]
CASES = (("filter", np.float64), ("filter", np.float32), ("ekf", np.float64), ("ekf", np.float32))


def one_run(args) -> dict:
    """One seed: every (estimator, dtype) case on the same data; ATE, NEES, ms/step or the failure."""
    seed, duration = args
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
    from rvio2_gtsam.evaluation import nees_orientation_position
    from rvio2_gtsam.evaluation.trajectory import interpolate
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    ds = simulate(SimConfig(duration=duration, seed=seed)).dataset
    out = {}
    for est, dt in CASES:
        key = f"{est} {np.dtype(dt).name}"
        try:
            res = run_estimator(est, ds, model_for(ds), init="groundtruth", dtype=dt)
        except (np.linalg.LinAlgError, FloatingPointError, ValueError) as err:
            out[key] = {"failed": f"{type(err).__name__}: {err}"}
            continue
        truth = interpolate(ds.groundtruth, res.t_ns)
        n = nees_orientation_position(res.trajectory(), truth, res.cov_theta, res.cov_p, max_diff_ns=0)
        out[key] = {"ate_m": float(ate_against_groundtruth(res, ds).rmse_m),
                    "nees_orientation": float(np.mean(n.orientation[1:])),
                    "nees_position": float(np.mean(n.position[1:])),
                    "finite": bool(np.all(np.isfinite(res.p_G_I))), "ms_per_step": float(res.ms_per_step)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "float32.md")
    args = ap.parse_args()
    t0 = time.perf_counter()
    jobs = [(s, args.duration) for s in range(args.runs)]
    workers = args.workers or os.cpu_count() or 1
    if workers == 1:
        records = [one_run(j) for j in jobs]
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            records = list(pool.map(one_run, jobs))
    wall = time.perf_counter() - t0
    lines = ["# float32 against float64: square-root filter and EKF", "",
             f"`python benchmarks/float32.py --runs {args.runs} --duration {args.duration:g}` "
             f"({wall / 60:.1f} min wall). Simulated `handheld`, {args.duration:g} s, 150 features, true "
             "calibration, started at the true state; per seed, the four cases run on the same data.", "",
             "| seed | case | ATE m | ATE change vs float64 | mean NEES ori | mean NEES pos | ms/step |",
             "|---:|---|---:|---:|---:|---:|---:|"]
    worst = {"filter": 0.0, "ekf": 0.0}
    for seed, rec in enumerate(records):
        for est, dt in CASES:
            key = f"{est} {np.dtype(dt).name}"
            r = rec[key]
            if "failed" in r:
                lines.append(f"| {seed} | {key} | failed: {r['failed']} | | | | |")
                worst[est] = np.inf
                continue
            ref = rec[f"{est} float64"].get("ate_m", np.nan)
            change = (r["ate_m"] - ref) / ref
            if dt is np.float32:
                worst[est] = max(worst[est], abs(change))
            lines.append(f"| {seed} | {key} | {r['ate_m']:.4f} | {100 * change:+.2f} % | {r['nees_orientation']:.2f} | "
                         f"{r['nees_position']:.2f} | {r['ms_per_step']:.0f} |")
    lines += ["", f"Largest |ATE change| of float32: square-root filter {100 * worst['filter']:.2f} %, "
              f"EKF {100 * worst['ekf']:.2f} %. Requirement for the square-root filter: ≤ 2 %: "
              f"{'met' if worst['filter'] <= 0.02 else 'NOT met'}.", ""]
    write_report(args.out, lines)


if __name__ == "__main__":
    main()
