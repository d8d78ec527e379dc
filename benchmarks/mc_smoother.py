"""Monte Carlo consistency of the oracle smoother: simulated ``handheld`` runs with the
true calibration, started from the true state plus a draw from the prior; mean NEES of orientation
and position against the two-sided 95% bounds, χ²/dof and ATE. (The ATE comparison with the
world-centric baseline, both from the exact truth, is benchmarks/ate_vs_baseline.py.)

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
    lo, hi = stats["bounds"]
    rows = ["| seed | ATE m | ATE deg | χ²/dof | ms/step |", "|---:|---:|---:|---:|---:|"]
    for r in records:
        rows.append(f"| {r.spec.seed} | {r.ate_m:.4f} | {r.ate_deg:.3f} | {r.chi2_per_dof:.3f} | {r.ms_per_step:.0f} |")
    ate_s = np.mean([r.ate_m for r in records])
    text = "\n".join([
        "# Oracle smoother: Monte Carlo consistency",
        "",
        f"`python benchmarks/mc_smoother.py --runs {args.runs} --duration {args.duration:g} --window {args.window}`"
        f" ({wall:.0f} s wall).",
        "",
        f"Simulated `handheld`, {args.duration:g} s each, true calibration, 150 features, 1 px noise; the smoother "
        "(relinearizing fixed-lag smoother, smoother/fixed_lag.py, over the robocentric terms, window "
        f"{args.window}) starts from the true state plus one draw from its prior. NEES of orientation and position "
        "(3 DoF each) at every image, "
        f"averaged over the {args.runs} runs and then over time.",
        "",
        "| quantity | value | two-sided 95% bounds for the mean |",
        "|---|---:|---|",
        f"| mean NEES orientation | {stats['orientation']:.2f} | [{lo:.2f}, {hi:.2f}] |",
        f"| mean NEES position | {stats['position']:.2f} | [{lo:.2f}, {hi:.2f}] |",
        f"| steps with the run-mean inside the bounds (orientation / position) | "
        f"{100 * stats['fraction_inside_orientation']:.0f}% / {100 * stats['fraction_inside_position']:.0f}% | |",
        f"| mean χ²/dof | {np.mean([r.chi2_per_dof for r in records]):.3f} | |",
        f"| mean ATE (posyaw) | {ate_s:.4f} m (from a sampled start; see ate_vs_baseline.md for the "
        "comparison with the baseline from the exact truth) | |",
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
