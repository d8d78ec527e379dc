"""Monte Carlo consistency of the oracle smoother (issue 3): simulated ``handheld`` runs with the
true calibration, started from ground truth; mean NEES of orientation and position against the
two-sided 95% bounds, χ²/dof and ATE, and the world-centric GTSAM baseline on the same data.

    python benchmarks/mc_smoother.py [--runs 10] [--duration 20] [--workers N] [--dask ADDRESS]

Writes docs/results/mc_smoother.md and docs/results/mc_smoother_nees.png.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rvio2_gtsam.studies.montecarlo import RunSpec, mean_nees, run_many  # noqa: E402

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
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--window", type=int, default=15)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--dask", default=None, help="dask.distributed scheduler address")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    args = ap.parse_args()
    specs = [RunSpec(seed=s, duration=args.duration, window=args.window) for s in range(args.runs)]
    t0 = time.perf_counter()
    records = run_many(specs, workers=args.workers, dask_address=args.dask)
    wall = time.perf_counter() - t0
    stats = mean_nees(records)
    base = [baseline_ate(s, args.duration, args.window) for s in range(args.runs)]
    lo, hi = stats["bounds"]
    rows = ["| seed | ATE m | ATE deg | baseline ATE m | baseline ATE deg | χ²/dof | ms/step |", "|---:|---:|---:|---:|---:|---:|---:|"]
    for r, b in zip(records, base):
        rows.append(f"| {r.spec.seed} | {r.ate_m:.4f} | {r.ate_deg:.3f} | {b[0]:.4f} | {b[1]:.3f} | "
                    f"{r.chi2_per_dof:.3f} | {r.ms_per_step:.0f} |")
    ate_s = np.mean([r.ate_m for r in records])
    ate_b = np.mean([b[0] for b in base])
    text = "\n".join([
        "# Oracle smoother: Monte Carlo consistency",
        "",
        f"`python benchmarks/mc_smoother.py --runs {args.runs} --duration {args.duration:g} --window {args.window}`"
        f" ({wall:.0f} s wall).",
        "",
        f"Simulated `handheld`, {args.duration:g} s each, true calibration, 150 features, 1 px noise; the smoother "
        "(BatchFixedLagSmoother over the robocentric terms, window "
        f"{args.window}) starts from ground truth. NEES of orientation and position (3 DoF each) at every image, "
        f"averaged over the {args.runs} runs and then over time.",
        "",
        "| quantity | value | two-sided 95% bounds for the mean |",
        "|---|---:|---|",
        f"| mean NEES orientation | {stats['orientation']:.2f} | [{lo:.2f}, {hi:.2f}] |",
        f"| mean NEES position | {stats['position']:.2f} | [{lo:.2f}, {hi:.2f}] |",
        f"| steps with the run-mean inside the bounds (orientation / position) | "
        f"{100 * stats['fraction_inside_orientation']:.0f}% / {100 * stats['fraction_inside_position']:.0f}% | |",
        f"| mean χ²/dof | {np.mean([r.chi2_per_dof for r in records]):.3f} | |",
        f"| mean ATE (posyaw) smoother / world-centric GTSAM baseline | {ate_s:.4f} m / {ate_b:.4f} m "
        f"(ratio {ate_s / ate_b:.2f}) | |",
        "",
        *rows,
        "",
        "![NEES](mc_smoother_nees.png)",
        "",
    ])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "mc_smoother.md").write_text(text)
    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for a, key, name in zip(ax, ["orientation_per_step", "position_per_step"], ["orientation", "position"]):
        a.plot(stats["t_s"], stats[key], label=f"mean NEES {name} ({args.runs} runs)")
        a.axhline(lo, color="k", ls="--", lw=0.8)
        a.axhline(hi, color="k", ls="--", lw=0.8, label="95% bounds")
        a.axhline(3, color="g", lw=0.8)
        a.set_ylabel("NEES")
        a.legend(loc="upper right", fontsize=8)
    ax[1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(args.out / "mc_smoother_nees.png", dpi=120)
    print(text)


if __name__ == "__main__":
    main()
