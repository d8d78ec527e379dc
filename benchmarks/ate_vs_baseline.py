"""The oracle smoother against the world-centric GTSAM baseline (the independent check of
the whole oracle): both from the exact ground-truth state, same data, same window, same
measurement policy; ATE after position-and-yaw alignment.

    python benchmarks/ate_vs_baseline.py [--runs 5] [--duration 20] [--workers N]

Writes docs/results/ate_vs_baseline.md.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from rvio2_gtsam.studies.montecarlo import RunSpec, run_many

ROOT = Path(__file__).resolve().parents[1]


def baseline_ate(seed: int, duration: float, window: int) -> tuple[float, float]:
    from rvio2_gtsam.baseline import run_worldcentric
    from rvio2_gtsam.evaluation import ate
    from rvio2_gtsam.evaluation.trajectory import interpolate
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    ds = simulate(SimConfig(duration=duration, seed=seed)).dataset
    r = run_worldcentric(ds, window=window, init="groundtruth", imu_hold="linear")
    truth = interpolate(ds.groundtruth, r.t_ns)
    a = ate(r, truth, alignment="posyaw", max_diff_ns=0)
    return float(a.rmse_m), float(a.rmse_deg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--window", type=int, default=15)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    args = ap.parse_args()
    t0 = time.perf_counter()
    specs = [RunSpec(seed=s, duration=args.duration, window=args.window, init="groundtruth") for s in range(args.runs)]
    records = run_many(specs, workers=args.workers)
    base = [baseline_ate(s, args.duration, args.window) for s in range(args.runs)]
    wall = time.perf_counter() - t0
    rows = ["| seed | smoother ATE m | baseline ATE m | smoother ATE deg | baseline ATE deg |", "|---:|---:|---:|---:|---:|"]
    for r, b in zip(records, base):
        rows.append(f"| {r.spec.seed} | {r.ate_m:.4f} | {b[0]:.4f} | {r.ate_deg:.3f} | {b[1]:.3f} |")
    s_m, b_m = np.mean([r.ate_m for r in records]), np.mean([b[0] for b in base])
    s_d, b_d = np.mean([r.ate_deg for r in records]), np.mean([b[1] for b in base])
    text = "\n".join([
        "# Oracle smoother vs world-centric GTSAM baseline", "",
        f"`python benchmarks/ate_vs_baseline.py --runs {args.runs} --duration {args.duration:g} --window {args.window}`"
        f" ({wall:.0f} s wall).", "",
        f"Simulated `handheld`, {args.duration:g} s, true calibration; both estimators start from the exact "
        "ground-truth state. Baseline: `rvio2_gtsam.baseline.run_worldcentric` (ImuFactor + "
        "BetweenFactorConstantBias + SmartProjectionPoseFactorCal3DS2 in an ISAM2 fixed-lag smoother, "
        "midpoint IMU integration); oracle: the robocentric terms of `factors/` in the relinearizing fixed-lag smoother (rvio2_gtsam/smoother/fixed_lag.py).", "",
        *rows, "",
        f"Mean ATE: smoother {s_m:.4f} m / {s_d:.3f}°, baseline {b_m:.4f} m / {b_d:.3f}°; "
        f"ratio smoother/baseline {s_m / b_m:.2f} (position), {s_d / b_d:.2f} (orientation).", ""])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ate_vs_baseline.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
