"""Online calibration in the R-VIO2 paper's configuration (``--with time_offset --with
extrinsic_rotation --with extrinsic_translation``), issues 3 and 4. Two scenarios:

- ``hidden``: the data hide an extrinsic rotation of 2° about every axis, a (3, −3, 3) cm
  translation and a 10 ms time offset; the estimator starts from the nominal calibration.
- ``paper_start``: the data's calibration is the true one; the estimator starts from the
  R-VIO2 paper's starting point: the closest axis-aligned rotation, zero translation, zero t_d.

Reports each parameter's estimate ± 3σ over time against the truth.

    python benchmarks/calib_online.py [--estimator smoother|filter|ekf] [--scenario hidden|paper_start]
                                        [--duration 30] [--seed 0]

Writes docs/results/calib_<estimator>_<scenario>[_seed<N>].md and .png (no suffix for seed 0).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from factors.effects import get_effect  # noqa: E402
from rvio2_gtsam.estimator.model import PAPER_CONFIGURATION, model_for  # noqa: E402
from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator  # noqa: E402
from rvio2_gtsam.sim.simulate import SimConfig, simulate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HIDDEN = {"time_offset": [0.010], "extrinsic_rotation": list(np.radians([2.0, 2.0, 2.0])),
          "extrinsic_translation": [0.03, -0.03, 0.03]}


def paper_start(nominal) -> dict:
    """R-VIO2's starting point as effect values: the axis-aligned rotation closest to R_IC, p_I_C = 0, t_d = 0."""
    from factors.so3 import log

    R = nominal.R_IC
    axis = np.zeros((3, 3))
    for j in range(3):  # each column to the nearest ± unit axis
        i = int(np.argmax(np.abs(R[:, j])))
        axis[i, j] = np.sign(R[i, j])
    return {"time_offset": np.array([0.0]), "extrinsic_rotation": log(R.T @ axis),
            "extrinsic_translation": -nominal.p_I_C}


def calibration_run(duration: float, seed: int, estimator: str = "smoother", init: str = "rest",
                    scenario: str = "hidden", **options):
    """Simulate, estimate the paper's calibration online; (result, sim, summary rows)."""
    sim = simulate(SimConfig(duration=duration, seed=seed, effects=HIDDEN if scenario == "hidden" else {}))
    start = paper_start(sim.nominal) if scenario == "paper_start" else None
    model = model_for(sim.dataset, PAPER_CONFIGURATION, start)
    res = run_estimator(estimator, sim.dataset, model, init=init, **options)
    rows = []
    for name in PAPER_CONFIGURATION:
        e = get_effect(name)
        truth = e.value(sim.truth, sim.nominal)
        est, sig = res.effects[name][-1], res.effect_sigmas[name][-1]
        for i, p in enumerate(e.params):
            rows.append((name, p, float(truth[i]), float(est[i]), float(sig[i]), float(abs(est[i] - truth[i]) / sig[i])))
    return res, sim, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--estimator", default="smoother")
    ap.add_argument("--scenario", choices=["hidden", "paper_start"], default="hidden")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    args = ap.parse_args()
    t0 = time.perf_counter()
    res, sim, rows = calibration_run(args.duration, args.seed, args.estimator, scenario=args.scenario)
    tag = f"{args.estimator}_{args.scenario}" + (f"_seed{args.seed}" if args.seed else "")
    wall = time.perf_counter() - t0
    a = ate_against_groundtruth(res, sim.dataset)
    what = ("Hidden in the data (sensor.yaml keeps the nominal EuRoC calibration, the estimator starts there): "
            "extrinsic rotation 2° about each axis, translation (3, −3, 3) cm, time offset 10 ms"
            if args.scenario == "hidden" else
            "The data's calibration is the truth; the estimator starts from R-VIO2's starting point (closest "
            "axis-aligned rotation, zero translation, zero time offset)")
    lines = [f"# Online calibration ({args.estimator}, {args.scenario}), the R-VIO2 paper's configuration", "",
             f"`python benchmarks/calib_online.py --estimator {args.estimator} --scenario {args.scenario} "
             f"--duration {args.duration:g} --seed {args.seed}` ({wall:.0f} s wall, {res.ms_per_step:.0f} ms/step).", "",
             f"{what}; `handheld`, {args.duration:g} s, initialized at rest. χ²/dof {res.chi2_per_dof:.3f}, "
             f"ATE {a.rmse_m:.4f} m / {a.rmse_deg:.3f}°.", "",
             "| effect | parameter | truth | estimate | σ | |error|/σ |", "|---|---|---:|---:|---:|---:|"]
    for name, p, tr, est, sig, z in rows:
        lines.append(f"| {name} | {p} | {tr:.5f} | {est:.5f} | {sig:.5f} | {z:.2f} |")
    lines += ["", f"All within 3σ: {all(r[-1] < 3 for r in rows)}.", "", f"![calibration](calib_{tag}.png)", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"calib_{tag}.md").write_text("\n".join(lines))
    t = (res.t_ns - res.t_ns[0]) * 1e-9
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    scale = {"time_offset": 1e3, "extrinsic_rotation": np.degrees(1.0), "extrinsic_translation": 100.0}
    unit = {"time_offset": "ms", "extrinsic_rotation": "deg", "extrinsic_translation": "cm"}
    for ax, name in zip(axes, PAPER_CONFIGURATION):
        e, s = get_effect(name), scale[name]
        truth = e.value(sim.truth, sim.nominal)
        for i in range(e.dim):
            v, sg = res.effects[name][:, i] * s, res.effect_sigmas[name][:, i] * s
            line, = ax.plot(t, v, label=e.params[i])
            ax.fill_between(t, v - 3 * sg, v + 3 * sg, color=line.get_color(), alpha=0.2)
            ax.axhline(truth[i] * s, color=line.get_color(), ls="--", lw=0.8)
        ax.set_ylabel(f"{name} [{unit[name]}]", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("estimate ± 3σ (shaded) and truth (dashed)", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out / f"calib_{tag}.png", dpi=120)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
