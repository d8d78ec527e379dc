"""The initializer in motion against the true state: simulated runs cut ``--start`` seconds into the
motion (no rest in the data), the square-root filter started by the dynamic initializer
(estimator/motion_init.py) and the same filter on the same span started from the true state at the
same image; ATE of both (4-DoF aligned), their ratio, the NEES of the run from the initializer over the
Monte Carlo (two-sided 95 % bounds of the mean over runs), the initializer's wall time. Then the starts
it must refuse: pure translation (``constant_acceleration``: no rotation) and a hover (a rig that wobbles
by 1° in place: no parallax), each with the reason it gives.

    python benchmarks/motion_init.py [--seeds 4] [--first-seed 300] [--duration 14] [--start 5] [--workers 2]

Writes docs/results/motion_init.md.
"""
from __future__ import annotations

import argparse
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TRAJECTORIES = ("handheld", "planar", "one_axis")


def one_run(args):
    import rvio2_gtsam  # noqa: F401  (one BLAS thread)
    from rvio2_gtsam.errors import DataError
    from rvio2_gtsam.estimator.initialization import initialize
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
    from rvio2_gtsam.estimator.steps import slice_dataset, with_steps
    from rvio2_gtsam.evaluation import nees_orientation_position
    from rvio2_gtsam.evaluation.align import RigidTransform, apply_transform
    from rvio2_gtsam.evaluation.trajectory import interpolate, rotations_from_wxyz
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    trajectory, seed, duration, start = args
    sim = simulate(SimConfig(trajectory=trajectory, duration=duration, seed=seed))
    ds = slice_dataset(sim.dataset, start, None)
    model = model_for(ds)
    calib = model.calibration({})
    t0 = time.perf_counter()
    try:
        init = initialize("motion", with_steps(ds), calib, model=model)
    except DataError as err:
        return dict(trajectory=trajectory, seed=seed, refused=str(err))
    init_s = time.perf_counter() - t0
    moving = run_estimator("filter", ds, model, init=init)
    # the same span from the true state at the same image
    t_first = (int(ds.images.t_ns[init.k0]) - int(ds.imu.t_ns[0])) * 1e-9
    ds_true = slice_dataset(ds, t_first - 0.02, None)  # an IMU sample before the image, no earlier image
    true = run_estimator("filter", ds_true, model, init="groundtruth")
    a_m, a_t = ate_against_groundtruth(moving, ds), ate_against_groundtruth(true, ds_true)
    # the estimator's G is its first pose made gravity-aligned, fixed (σ ≈ 0): its NEES is that of the poses
    # relative to the first one, the truth moved onto the estimate at the first pose
    est = moving.trajectory()
    truth = interpolate(ds.groundtruth, moving.t_ns)
    R_e0, R_t0 = rotations_from_wxyz(est.q_wxyz[:1])[0], rotations_from_wxyz(truth.q_wxyz[:1])[0]
    R = R_e0 @ R_t0.T
    truth = apply_transform(truth, RigidTransform(R, est.p[0] - R @ truth.p[0]))
    n = nees_orientation_position(est, truth, moving.cov_theta, moving.cov_p, max_diff_ns=0)
    return dict(trajectory=trajectory, seed=seed, init_s=init_s, first_ns=int(moving.t_ns[0]), first_true=int(true.t_ns[0]),
                ate_motion=a_m.rmse_m, ate_true=a_t.rmse_m, chi2_motion=moving.chi2_per_dof, chi2_true=true.chi2_per_dof,
                nees_o=n.orientation, nees_p=n.position, motion=init.motion)


def refused(case: str, seed: int, duration: float, start: float) -> str:
    import rvio2_gtsam  # noqa: F401
    from rvio2_gtsam.errors import DataError
    from rvio2_gtsam.estimator.initialization import initialize
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.steps import slice_dataset, with_steps
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    if case == "hover":
        spec = hover_trajectory(Path(tempfile.mkdtemp()) / "hover.tum", duration)
    else:
        spec = case
    sim = simulate(SimConfig(trajectory=spec, duration=duration, seed=seed))
    ds = slice_dataset(sim.dataset, start, None)
    model = model_for(ds)
    try:
        init = initialize("auto", with_steps(ds), model.calibration({}), model=model)
    except DataError as err:
        return f"refused: {err}"
    return f"NOT refused: {init.notes[0]}"


def hover_trajectory(path: Path, duration: float) -> str:
    """A TUM file of a rig hovering in place, wobbling by 1° about each axis at 1.3–1.9 Hz."""
    from scipy.spatial.transform import Rotation

    t = np.arange(0.0, duration + 1.0, 0.05)
    eul = np.radians(1.0) * np.column_stack([np.sin(2 * np.pi * 1.3 * t), np.sin(2 * np.pi * 1.7 * t + 1),
                                             np.sin(2 * np.pi * 1.9 * t + 2)])
    q = Rotation.from_euler("ZYX", eul).as_quat()  # x y z w
    p = 0.002 * np.column_stack([np.sin(2 * np.pi * 1.1 * t), np.cos(2 * np.pi * 1.4 * t), np.sin(2 * np.pi * 0.9 * t)])
    path.write_text("".join(f"{ti:.6f} {a:.6f} {b:.6f} {c:.6f} {q1:.8f} {q2:.8f} {q3:.8f} {q0:.8f}\n"
                            for ti, (a, b, c), (q1, q2, q3, q0) in zip(t, p, q)))
    return str(path)


def main() -> None:
    from rvio2_gtsam.evaluation import nees_bounds

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=300)
    ap.add_argument("--duration", type=float, default=14.0)
    ap.add_argument("--start", type=float, default=5.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "motion_init.md")
    args = ap.parse_args()
    t_wall = time.perf_counter()
    jobs = [(tr, args.first_seed + s, args.duration, args.start) for tr in TRAJECTORIES for s in range(args.seeds)]
    with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        runs = list(pool.map(one_run, jobs))
        bad = list(pool.map(refused, ["constant_acceleration", "hover"], [args.first_seed] * 2, [args.duration] * 2,
                            [args.start] * 2))
    lines = ["# Initialization in motion against the true state", "",
             f"`python benchmarks/motion_init.py --seeds {args.seeds} --first-seed {args.first_seed} --duration "
             f"{args.duration:g} --start {args.start:g} --workers {args.workers}` ({time.perf_counter() - t_wall:.0f} s wall). "
             f"Simulated, 120 features, 1 px; the data cut {args.start:g} s into the motion (no rest). The square-root "
             "filter started by the initializer in motion, and the same filter on the same span started from the true "
             "state at the same image.", "",
             "| trajectory | seed | rotation in the window [°] | tilt σ [°] | v σ [m/s] | batch χ²/dof | initializer [s] | "
             "ATE from the initializer [m] | ATE from the true state [m] | ratio | χ²/dof |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    refusals = [r for r in runs if "refused" in r]
    runs = [r for r in runs if "refused" not in r]
    for r in refusals:
        lines.append(f"| {r['trajectory']} | {r['seed']} | refused: {r['refused']} | | | | | | | | |")
    for r in runs:
        m = r["motion"]
        assert r["first_ns"] == r["first_true"], "the two runs must start at the same image"
        lines.append(f"| {r['trajectory']} | {r['seed']} | {m['rotation_deg']:.0f} | {m['tilt_sigma_deg']:.2f} | "
                     f"{m['velocity_sigma']:.3f} | {m['chi2_dof']:.2f} | {r['init_s']:.1f} | {r['ate_motion']:.4f} | "
                     f"{r['ate_true']:.4f} | {r['ate_motion'] / r['ate_true']:.2f} | {r['chi2_motion']:.3f} |")
    ratios = np.array([r["ate_motion"] / r["ate_true"] for r in runs])
    n = min(len(r["nees_o"]) for r in runs)
    no = np.mean([r["nees_o"][1:n] for r in runs], axis=0)
    npos = np.mean([r["nees_p"][1:n] for r in runs], axis=0)
    lo, hi = nees_bounds(3, len(runs))
    lines += ["", f"Refused: {len(refusals)} of {len(refusals) + len(runs)} runs cut in motion. "
              f"ATE ratio: median {np.median(ratios):.2f}, largest {ratios.max():.2f} (of {len(runs)} runs). "
              f"Mean NEES over the {len(runs)} runs and the steps: orientation {no.mean():.2f}, position {npos.mean():.2f} "
              f"(95 % bounds of the mean over {len(runs)} runs: [{lo:.2f}, {hi:.2f}]; steps outside: orientation "
              f"{np.mean((no < lo) | (no > hi)):.0%}, position {np.mean((npos < lo) | (npos > hi)):.0%}).", "",
              "## Starts it refuses", "",
              "| data | what the initializer says |", "|---|---|",
              f"| pure translation (`constant_acceleration`, seed {args.first_seed}) | {bad[0]} |",
              f"| hover (1° wobble in place, seed {args.first_seed}) | {bad[1]} |"]
    lines += ["", "The window's length: [motion_init_window.md](motion_init_window.md). Real recordings cut in flight: "
              "[motion_init_real.md](motion_init_real.md)."]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
