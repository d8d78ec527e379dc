"""Cost of the oracle smoother: ms per image step on ``handheld`` data with 150
features, against the world-centric GTSAM baseline (ISAM2, GTSAM's own C++ factors) on the
same data in the same run.

    python benchmarks/bench_smoother.py [--duration 60] [--window 15]

Writes docs/results/bench_smoother.md.
"""
from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

from rvio2_gtsam.baseline import run_worldcentric
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import ate_against_groundtruth
from rvio2_gtsam.evaluation import ate
from rvio2_gtsam.evaluation.trajectory import interpolate
from rvio2_gtsam.sim.simulate import SimConfig, simulate
from rvio2_gtsam.smoother.oracle import OracleSmoother
from rvio2_gtsam.studies.report import write_report

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--window", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "bench_smoother.md")
    args = ap.parse_args()
    sim = simulate(SimConfig(duration=args.duration, seed=args.seed))
    ds = sim.dataset
    t0 = time.perf_counter()
    res = OracleSmoother(ds, model_for(ds), window=args.window, init="groundtruth").run(progress=True)
    t_smoother = time.perf_counter() - t0
    a = ate_against_groundtruth(res, ds)
    t0 = time.perf_counter()
    base = run_worldcentric(ds, window=args.window, init="groundtruth")
    t_base = time.perf_counter() - t0
    b = ate(base, interpolate(ds.groundtruth, base.t_ns), alignment="posyaw", max_diff_ns=0)
    period_ms = 1e3 / ds.camera_sensor.rate_hz
    lines = [
        "# Oracle smoother: cost per step", "",
        f"`python benchmarks/bench_smoother.py --duration {args.duration:g} --window {args.window}` on "
        f"{platform.machine()}, Python {platform.python_version()}; `handheld`, {len(ds.images)} images, "
        f"{len(ds.tracks)} observations (150 features per image).", "",
        "| estimator | ms per step | × real time (20 Hz) | total s | ATE m | ATE deg | χ²/dof |",
        "|---|---:|---:|---:|---:|---:|---:|",
        f"| oracle smoother (fixed_lag.py: GTSAM LM + elimination, Python terms, LM to convergence) | {res.ms_per_step:.1f} | "
        f"{res.ms_per_step / period_ms:.2f} | {t_smoother:.0f} | {a.rmse_m:.4f} | {a.rmse_deg:.3f} | {res.chi2_per_dof:.3f} |",
        f"| world-centric baseline (ISAM2, GTSAM C++ factors) | {base.ms_per_step:.1f} | {base.ms_per_step / period_ms:.2f} | "
        f"{t_base:.0f} | {b.rmse_m:.4f} | {b.rmse_deg:.3f} | |",
        "", f"Ratio oracle / baseline: {res.ms_per_step / base.ms_per_step:.1f}× per step. The oracle is a reference, "
        "not a real-time estimator: every step re-linearizes every Python term of the window.", ""]
    write_report(args.out, lines)


if __name__ == "__main__":
    main()
