"""Accuracy and cost of the independent world-centric GTSAM baseline on 60 s of ``handheld`` motion.

    python benchmarks/bench_baseline.py [--duration 60] [--seed 0] [--window 15] [--no-batch]

Writes docs/results/baseline_worldcentric.md: ATE (position-and-yaw alignment) and ms per image
step of ``rvio2_gtsam.baseline.run_worldcentric`` for both initializations, plus two diagnostics:
the same run with linearly interpolated IMU samples instead of the zero-order hold, and the
``BatchFixedLagSmoother`` instead of ISAM2; and the mean χ² of GTSAM's ``ImuFactor`` at the true
states (9 dof) under each IMU hold, which shows how much of the error is IMU discretization.
"""
from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path
from types import SimpleNamespace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from rvio2_gtsam.baseline import run_worldcentric
from rvio2_gtsam.baseline.worldcentric import _groundtruth_state, _imu_params, _integrate
from rvio2_gtsam.evaluation import ate
from rvio2_gtsam.sim.simulate import SimConfig, simulate
from rvio2_gtsam.studies.report import write_report

ROOT = Path(__file__).resolve().parents[1]


def imu_chi2_at_truth(ds, hold: str) -> float:
    """Mean χ² (9 dof) of ``ImuFactor`` between consecutive images, at the true states and biases."""
    params = _imu_params(ds.imu_sensor)
    t = np.asarray(ds.images.t_ns, np.int64) + int(round(ds.camera_sensor.timeshift_cam_imu * 1e9))
    gt = ds.groundtruth
    states = {}

    def truth(tk: int):  # the ground-truth row when a stamp coincides (simulated data), else interpolated
        if tk not in states:
            i = int(np.searchsorted(gt.t_ns, tk))
            if i < len(gt.t_ns) and gt.t_ns[i] == tk and gt.v is not None and gt.b_w is not None:
                R = gtsam.Rot3.Quaternion(*gt.q_wxyz[i])
                states[tk] = (gtsam.Pose3(R, gt.p[i]), gt.v[i], gtsam.imuBias.ConstantBias(gt.b_a[i], gt.b_w[i]))
            else:
                states[tk] = _groundtruth_state(ds, tk)[:3]
        return states[tk]

    chi2 = []
    for k in range(1, len(t)):
        P0, v0, b0 = truth(int(t[k - 1]))
        P1, v1, _ = truth(int(t[k]))
        pim = gtsam.PreintegratedImuMeasurements(params, b0)
        _integrate(pim, ds.imu, int(t[k - 1]), int(t[k]), hold)
        f = gtsam.ImuFactor(X(0), V(0), X(1), V(1), B(0), pim)
        vals = gtsam.Values()
        for key, val in ((X(0), P0), (X(1), P1), (B(0), b0)):
            vals.insert(key, val)
        vals.insert(V(0), v0)
        vals.insert(V(1), v1)
        chi2.append(2.0 * f.error(vals))
    return float(np.mean(chi2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--window", type=int, default=15)
    ap.add_argument("--no-batch", action="store_true", help="skip the (slow) BatchFixedLagSmoother run")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "baseline_worldcentric.md")
    args = ap.parse_args()

    sim = simulate(SimConfig(duration=args.duration, seed=args.seed))
    ds = sim.dataset
    runs = [("ISAM2, zero-order hold, init groundtruth", dict(init="groundtruth")),
            ("ISAM2, zero-order hold, init rest", dict(init="rest")),
            ("ISAM2, linear IMU interpolation, init groundtruth (diagnostic)", dict(init="groundtruth", imu_hold="linear"))]
    if not args.no_batch:
        runs.append(("BatchFixedLagSmoother, zero-order hold, init groundtruth (cross-check)",
                     dict(init="groundtruth", smoother="batch")))
    rows, details = [], []
    for name, kw in runs:
        t0 = time.perf_counter()
        r = run_worldcentric(ds, window=args.window, **kw)
        wall = time.perf_counter() - t0
        a = ate(r, ds.groundtruth, alignment="posyaw")
        s = ate(SimpleNamespace(t_ns=r.t_ns, p=r.p_smoothed, q_wxyz=r.q_wxyz_smoothed), ds.groundtruth)
        rows.append(f"| {name} | {a.rmse_m:.4f} | {a.rmse_deg:.3f} | {s.rmse_m:.4f} | {r.ms_per_step:.1f} | "
                    f"{r.n_landmarks_used} / {r.n_factors_added} | {wall:.1f} |")
        details.append(f"- {name}: n_skipped = {r.n_skipped}")
        print(rows[-1], flush=True)
    chi_zoh, chi_lin = imu_chi2_at_truth(ds, "zoh"), imu_chi2_at_truth(ds, "linear")

    lines = [
        "# World-centric GTSAM baseline",
        "",
        f"`python benchmarks/bench_baseline.py --duration {args.duration:g} --seed {args.seed} "
        f"--window {args.window}` on {platform.machine()} (Python {platform.python_version()}, gtsam 4.3).",
        "",
        f"Data: simulated `handheld`, {args.duration:g} s, seed {args.seed}, no hidden effect (true calibration = "
        f"nominal); {len(ds.imu)} IMU samples, {len(ds.images)} images, {len(ds.tracks)} observations.",
        "",
        "Estimator (`rvio2_gtsam.baseline.run_worldcentric`): states `X(k)` Pose3 T_GI, `V(k)`, `B(k)` at every "
        "image; `ImuFactor` + `BetweenFactorConstantBias`; one `SmartProjectionPoseFactorCal3DS2` "
        "(JACOBIAN_SVD, ZERO_ON_DEGENERACY) per track or `window`-long sub-track; "
        f"`IncrementalFixedLagSmoother` (ISAM2, Cholesky) keeping {args.window + 1} states.",
        "",
        "ATE after position-and-yaw alignment against the ground truth at the image times; the "
        "trajectory is causal (each pose right after its own step); \"smoothed\" is each pose's last "
        "estimate before it left the window. ms/step: wall time of one image step (preintegration, "
        "factors, smoother update, estimate).",
        "",
        "| run | ATE m | ATE deg | ATE m (smoothed) | ms/step | landmarks valid / factors | total s |",
        "|---|---:|---:|---:|---:|---:|---:|",
        *rows,
        "",
        "Skipped (triangulation status of each smart factor when it was added; most degenerate / "
        "behind-camera / outlier ones are in the first ~1.5 s, when the data are at rest):",
        "",
        *details,
        "",
        "## IMU discretization",
        "",
        f"Mean χ² of `ImuFactor` between consecutive images at the true states (9 dof, expected ≈ 9): "
        f"zero-order hold **{chi_zoh:.1f}**, linear interpolation (midpoint) **{chi_lin:.1f}**.",
        "",
        "The simulator's IMU samples are instantaneous values at the sample stamps; holding each one "
        "until the next sample lags the signal by half a sample (2.5 ms at 200 Hz), an error mostly in "
        "rotation that is several times the gyroscope noise on this motion. It dominates the baseline's "
        "error (compare the zero-order-hold and linear rows) and biases the gyro-bias estimate. The "
        "project's robocentric IMU term interpolates the samples linearly (docs/conventions.md), so the "
        "oracle-vs-baseline comparison (benchmarks/ate_vs_baseline.py) uses the linear baseline.",
        "",
    ]
    write_report(args.out, lines)


if __name__ == "__main__":
    main()
