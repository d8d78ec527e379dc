"""Monte Carlo of the three estimators: the square-root filter (R-VIO2), the covariance
EKF (R-VIO) and the oracle smoother on the same simulated ``handheld`` runs, started from the
true state plus a draw from the prior. Mean NEES of orientation and position with two-sided 95%
bounds, RMSE of position and orientation, χ²/dof, ms/step; plus the filter's relinearization
study (0, 1, 2, 5 iterations) against the smoother on the same runs.

    python benchmarks/mc_filters.py [--runs 20] [--duration 15] [--workers N] [--dask ADDRESS]
                                    [--iterations 0 1 2 5] [--estimators filter ekf smoother]

Writes docs/results/mc_filters.md and docs/results/mc_filters_nees.png.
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


def label(spec: RunSpec) -> str:
    if spec.estimator == "smoother":
        return "smoother (oracle)"
    if "iterations" not in spec.options:
        return f"{spec.estimator} (default: adaptive)"
    return f"{spec.estimator} ({spec.options['iterations']} it., as in the paper)" if spec.options["iterations"] == 0 \
        else f"{spec.estimator} ({spec.options['iterations']} it.)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--window", type=int, default=15)
    ap.add_argument("--estimators", nargs="+", default=["filter", "ekf", "smoother"])
    ap.add_argument("--iterations", nargs="+", type=int, default=[0, 1, 2, 5], help="filter relinearization study")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--dask", default=None, help="dask.distributed scheduler address")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    ap.add_argument("--name", default="mc_filters")
    args = ap.parse_args()
    specs = []
    for est in args.estimators:
        # the filters' default (0 iterations + adaptive relinearization of large updates), then, for
        # the square-root filter, the fixed iteration counts of the study without the adaptive rule
        variants = [{}]
        if est == "filter":
            variants += [{"iterations": it, "relinearize_above": None} for it in args.iterations]
        for opts in variants:
            specs += [RunSpec(seed=s, estimator=est, duration=args.duration, window=args.window, options=opts)
                      for s in range(args.runs)]
    t0 = time.perf_counter()
    records = run_many(specs, workers=args.workers, dask_address=args.dask)
    wall = time.perf_counter() - t0
    groups: dict[str, list] = {}
    for r in records:
        groups.setdefault(label(r.spec), []).append(r)
    lo, hi = mean_nees(next(iter(groups.values())))["bounds"]
    lines = ["# Monte Carlo: square-root filter, EKF and oracle smoother", "",
             f"`python benchmarks/mc_filters.py --runs {args.runs} --duration {args.duration:g} --window {args.window}"
             f" --estimators {' '.join(args.estimators)} --iterations {' '.join(map(str, args.iterations))}`"
             f" ({wall / 60:.0f} min wall on {args.workers or 'all'} cores).", "",
             f"Simulated `handheld`, {args.duration:g} s per run, true calibration, 150 features, 1 px; every "
             "estimator starts from the true state plus one draw from its prior (same draw for all). NEES of "
             "orientation and position (3 DoF each) at every image, averaged over the runs, then over time. "
             f"Two-sided 95% bounds for the mean over {args.runs} runs: [{lo:.2f}, {hi:.2f}].", "",
             "| estimator | mean NEES orientation | mean NEES position | steps inside bounds (ori / pos) | "
             "RMSE position m | RMSE orientation deg | ATE m (posyaw) | χ²/dof | ms/step |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, recs in groups.items():
        st = mean_nees(recs)
        rmse_p = np.sqrt(np.mean([np.mean(r.pos_err**2) for r in recs]))
        rmse_o = np.sqrt(np.mean([np.mean(r.ori_err_deg**2) for r in recs]))
        lines.append(f"| {name} | {st['orientation']:.2f} | {st['position']:.2f} | "
                     f"{100 * st['fraction_inside_orientation']:.0f}% / {100 * st['fraction_inside_position']:.0f}% | "
                     f"{rmse_p:.4f} | {rmse_o:.3f} | {np.mean([r.ate_m for r in recs]):.4f} | "
                     f"{np.mean([r.chi2_per_dof for r in recs]):.3f} | {np.mean([r.ms_per_step for r in recs]):.0f} |")
        ax[0].plot(st["t_s"], st["orientation_per_step"], label=name)
        ax[1].plot(st["t_s"], st["position_per_step"], label=name)
    for a, what in zip(ax, ("orientation", "position")):
        a.axhline(lo, color="k", ls="--", lw=0.8)
        a.axhline(hi, color="k", ls="--", lw=0.8)
        a.set_ylabel(f"mean NEES {what}")
        a.legend(fontsize=7, ncol=3)
    ax[1].set_xlabel("time [s]")
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / f"{args.name}_nees.png", dpi=120)
    lines += ["", "RMSE: root mean square over runs and steps of the position error norm and of the orientation "
              "error angle, without alignment (all estimators start in the true G).", "",
              f"![NEES]({args.name}_nees.png)", ""]
    (args.out / f"{args.name}.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
