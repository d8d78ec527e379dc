"""Relinearization study: the square-root filter with 0, 1, 2 and 5 iterations of its
update against the oracle smoother on the same simulated ``handheld`` runs, from the same start
(the true state plus one draw from the prior, the same draw for every estimator).

For each run and every image: the difference filter − smoother of orientation and position,
normalized by the smoother's covariance (``d² = δᵀ P_oracle⁻¹ δ``, 3 DoF each,
:func:`rvio2_gtsam.evaluation.crosscheck.crosscheck`). The smoother relinearizes its whole window
to convergence at every step; the filter with 0 iterations keeps every linearization point it
ever used, and its update is one Gauss-Newton step of the same cost (the equivalence tests).
What separates them is relinearization, so ``d²`` must shrink as the filter iterates.
Also ATE, mean NEES with two-sided 95% bounds, χ²/dof and ms/step.

    python benchmarks/relinearization.py [--runs 6] [--duration 10] [--iterations 0 1 2 5]
                                         [--workers N]

Writes docs/results/relinearization.md and docs/results/relinearization.png.
"""
from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rvio2_gtsam.evaluation import nees_bounds, nees_orientation_position  # noqa: E402
from rvio2_gtsam.evaluation.crosscheck import crosscheck  # noqa: E402
from rvio2_gtsam.evaluation.trajectory import interpolate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def one_run(args) -> dict:
    """Simulate one seed; run the smoother and the filter at every iteration count on it."""
    seed, duration, iterations, window = args
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    ds = simulate(SimConfig(duration=duration, seed=seed)).dataset
    out = {}
    runs = ([("smoother", {})] + [("filter", {"iterations": it, "relinearize_above": None}) for it in iterations]
            + [("filter", {})])  # the default: 0 iterations, adaptive relinearization of large updates
    oracle = None
    for est, opts in runs:
        res = run_estimator(est, ds, model_for(ds), window=window, init="sampled", init_seed=seed, **opts)
        truth = interpolate(ds.groundtruth, res.t_ns)
        nees = nees_orientation_position(res.trajectory(), truth, res.cov_theta, res.cov_p, max_diff_ns=0)
        rec = {"ate_m": ate_against_groundtruth(res, ds).rmse_m, "nees_orientation": nees.orientation,
               "nees_position": nees.position, "chi2_per_dof": res.chi2_per_dof, "ms_per_step": res.ms_per_step}
        if est == "smoother":
            oracle = res
        else:
            cc = crosscheck(oracle, res.trajectory(), max_diff_ns=0)
            rec.update(d2_orientation=cc.d2_orientation, d2_position=cc.d2_position, t_s=(cc.t_ns - cc.t_ns[0]) * 1e-9)
        out["smoother" if est == "smoother" else opts.get("iterations", "adaptive")] = rec
    return out


def study(runs: int, duration: float, iterations, window: int = 15, workers: int | None = None, seed0: int = 0):
    """All runs; returns the list of per-run dicts of :func:`one_run`."""
    jobs = [(seed0 + s, duration, tuple(iterations), window) for s in range(runs)]
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        return [one_run(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(one_run, jobs))


def table(records, iterations) -> list[str]:
    """The Markdown table of the study."""
    lo, hi = nees_bounds(3, len(records))
    rows = ["| estimator | mean d² orientation vs smoother | mean d² position vs smoother | median d² position "
            "| ATE m | mean NEES orientation | mean NEES position | χ²/dof | ms/step |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for key in ["smoother"] + list(iterations) + ["adaptive"]:
        rs = [r[key] for r in records]
        n_ori = np.mean([np.mean(r["nees_orientation"][1:]) for r in rs])
        n_pos = np.mean([np.mean(r["nees_position"][1:]) for r in rs])
        common = (f"{np.mean([r['ate_m'] for r in rs]):.4f} | {n_ori:.2f} | {n_pos:.2f} | "
                  f"{np.mean([r['chi2_per_dof'] for r in rs]):.3f} | {np.mean([r['ms_per_step'] for r in rs]):.0f} |")
        if key == "smoother":
            rows.append(f"| smoother (oracle) | 0 | 0 | 0 | {common}")
        else:
            d_o = np.concatenate([r["d2_orientation"][1:] for r in rs])
            d_p = np.concatenate([r["d2_position"][1:] for r in rs])
            name = "filter, adaptive (default)" if key == "adaptive" else f"filter, {key} it."
            rows.append(f"| {name} | {d_o.mean():.3f} | {d_p.mean():.3f} | {np.median(d_p):.3f} | {common}")
    return rows + ["", f"NEES bounds (two-sided 95 %, mean over {len(records)} runs, 3 DoF): [{lo:.2f}, {hi:.2f}]."]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=6)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--window", type=int, default=15)
    ap.add_argument("--iterations", nargs="+", type=int, default=[0, 1, 2, 5])
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    args = ap.parse_args()
    t0 = time.perf_counter()
    records = study(args.runs, args.duration, args.iterations, args.window, args.workers)
    wall = time.perf_counter() - t0
    lines = ["# Relinearization: the square-root filter's iterations against the oracle smoother", "",
             f"`python benchmarks/relinearization.py --runs {args.runs} --duration {args.duration:g} "
             f"--iterations {' '.join(map(str, args.iterations))}` ({wall / 60:.0f} min wall on {os.cpu_count()} cores).",
             "",
             f"Simulated `handheld`, {args.duration:g} s per run, true calibration, window {args.window}; every "
             "estimator starts from the true state plus the same draw from its prior. d² = δᵀ P_smoother⁻¹ δ of the "
             "filter's pose minus the smoother's at every image (3 DoF each), averaged over images and runs. "
             "The filter without iterations is linearized once per term; the smoother relinearizes its whole "
             "window to convergence at every step; the iterated filter relinearizes the new terms (and "
             "re-triangulates their landmarks) at its own update, never the marginalized prior.", ""]
    lines += table(records, args.iterations)
    lines += ["", "![per-step d²](relinearization.png)", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "relinearization.md").write_text("\n".join(lines))
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    n = min(len(r[args.iterations[0]]["d2_position"]) for r in records)
    t = records[0][args.iterations[0]]["t_s"][:n]
    for it in args.iterations:
        for ax, key in zip(axes, ["d2_orientation", "d2_position"]):
            ax.semilogy(t[1:], np.mean([r[it][key][1:n] for r in records], axis=0), label=f"filter, {it} it.")
    for ax, what in zip(axes, ["orientation", "position"]):
        ax.set_ylabel(f"mean d² {what}\n(vs smoother)", fontsize=8)
        ax.axhline(3.0, color="k", ls=":", lw=0.8)
        ax.legend(fontsize=7)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("filter − smoother, normalized by the smoother's covariance (dotted: 3 = one σ per axis)", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out / "relinearization.png", dpi=120)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
