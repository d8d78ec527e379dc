"""When should the filter iterate an update? A study of the adaptive relinearization's trigger
(on the real V1_01 the default rule iterates 38 % of the steps, and an iteration costs
about a whole step).

The default rule iterates when the first correction ``δxᵀP⁻¹δx`` exceeds ``RELINEARIZE_ABOVE = 3``
(filter/driver.py). Under the linear-Gaussian model that correction has the expectation
``E = tr(I − P⁻¹P⁺)`` (the number of directions the update informs, each counted by its share of the
information), which grows with how informative the measurements are: precise real tracks make large
corrections that are not linearization errors. The option ``relinearize_relative = c`` iterates only
when the correction also exceeds ``c · E``. Compared here, in one call: the default, c = 2 and
c = 4, and the paper's filter (no iterations), on

1. the real EuRoC V1_01 (30 s, EqVIO's tracks, the measured noise model): iterated steps, ms/step
   (median of ``--repeats``), ATE, χ²/dof, and the distribution of correction / E;
2. the simulated Monte Carlo the default was tuned on (``handheld``, started from a draw of the
   prior): mean NEES of position and orientation (3 = consistent), ATE, iterated steps.

    python benchmarks/relinearize_trigger.py [--runs 20] [--duration 6] [--repeats 2]

Writes docs/results/relinearize_trigger.md. The default is unchanged by this study.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {"default (correction > 3)": {}, "c = 2": {"relinearize_relative": 2.0},
            "c = 4": {"relinearize_relative": 4.0}, "paper (no iterations)": {"relinearize_above": None}}


def ratios(ds, model, **kw) -> np.ndarray:
    """correction / E of every update whose correction exceeds the default's threshold."""
    from rvio2_gtsam.filter.driver import RELINEARIZE_ABOVE
    from rvio2_gtsam.filter.srf import SquareRootFilter

    f = SquareRootFilter(ds, model, **kw)
    seen = []
    original = f.iterations_after

    def spy(correction, expected=None):
        if correction > RELINEARIZE_ABOVE and expected is not None:
            seen.append(correction / expected())
        return original(correction, expected)

    f.iterations_after = spy
    f.run()
    return np.array(seen)


def real_rows(repeats: int) -> list[str]:
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.noise import noise_model
    from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
    from rvio2_gtsam.io import read_dataset
    from rvio2_gtsam.io.eqvio import import_eqvio

    with tempfile.TemporaryDirectory() as tmp:
        try:
            import_eqvio(Path(tmp) / "v101")
        except (FileNotFoundError, OSError, ValueError) as err:
            return [f"The real V1_01 was not run: {err}", ""]
        ds = read_dataset(Path(tmp) / "v101")
        model, _ = noise_model(ds, model_for(ds))
        rows = ["| rule | iterated steps | ms/step | ATE cm | χ²/dof |", "|---|---:|---:|---:|---:|"]
        for name, kw in VARIANTS.items():
            runs = [run_estimator("filter", ds, model, **kw) for _ in range(repeats)]
            res = runs[-1]
            ate = ate_against_groundtruth(res, ds)
            rows.append(f"| {name} | {res.extra['relinearized_steps']} of {len(res.t_ns) - 1} | "
                        f"{np.median([r.ms_per_step for r in runs]):.1f} | {100 * ate.rmse_m:.2f} | {res.chi2_per_dof:.4f} |")
        q = ratios(ds, model)
    return ["## Real EuRoC V1_01 (30 s, EqVIO's tracks)", "", *rows, "",
            f"correction / E of the {len(q)} updates above the default's threshold: median {np.median(q):.2f}, "
            f"90 % {np.quantile(q, 0.9):.2f}, max {q.max():.2f}.", ""]


def mc_rows(runs: int, duration: float) -> list[str]:
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.sim.simulate import SimConfig, simulate
    from rvio2_gtsam.studies.montecarlo import RunSpec, run_one

    rows = ["| rule | mean NEES position | mean NEES orientation | ATE cm (mean) | iterated steps (all runs) |",
            "|---|---:|---:|---:|---:|"]
    from rvio2_gtsam.filter.driver import RobocentricFilter

    original = RobocentricFilter.iterations_after
    for name, kw in VARIANTS.items():
        fired = []

        def counted(self, correction, expected=None):  # the runs are in this process: count the iterated updates
            n = original(self, correction, expected)
            fired.append(n > self.iterations)
            return n

        RobocentricFilter.iterations_after = counted
        try:
            recs = [run_one(RunSpec(seed=s, estimator="filter", duration=duration, init="sampled", options=dict(kw)))
                    for s in range(runs)]
        finally:
            RobocentricFilter.iterations_after = original
        rows.append(f"| {name} | {np.mean([np.mean(r.nees_position) for r in recs]):.2f} | "
                    f"{np.mean([np.mean(r.nees_orientation) for r in recs]):.2f} | "
                    f"{100 * np.mean([r.ate_m for r in recs]):.2f} | {sum(fired)} |")
    q = np.concatenate([ratios(d, model_for(d), init="sampled", init_seed=s) for s, d in
                        ((s, simulate(SimConfig(duration=duration, seed=s)).dataset) for s in range(runs))])
    q_text = (f"correction / E of the {len(q)} updates above the default's threshold: median {np.median(q):.2f}, "
              f"min {q.min():.2f}, max {q.max():.2f}." if q.size else "No update crossed the default's threshold.")
    return [f"## Simulated Monte Carlo ({runs} runs of {duration:g} s, `handheld`, started from a draw of the prior)", "",
            *rows, "", q_text, ""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "relinearize_trigger.md")
    args = ap.parse_args()
    from rvio2_gtsam.studies.report import write_report

    lines = ["# Adaptive relinearization: an absolute or a relative trigger", "",
             f"`python benchmarks/relinearize_trigger.py --runs {args.runs} --duration {args.duration:g} "
             f"--repeats {args.repeats}`. E = tr(I − P⁻¹P⁺), the correction's expectation under the linear model; "
             "'c = k' iterates when the correction exceeds both 3 and k·E. Mean NEES: 3 is consistent.", "",
             *real_rows(args.repeats), *mc_rows(args.runs, args.duration)]
    write_report(args.out, lines)


if __name__ == "__main__":
    main()
