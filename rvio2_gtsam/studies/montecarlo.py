"""Monte Carlo runner: one simulated data set per seed, one or more estimators on each, run on
every local core (``concurrent.futures``) or on a Dask cluster (``dask.distributed``, when a
scheduler address is given) for studies larger than one machine. Each run returns a small
picklable record: ATE, χ²/dof, the NEES of orientation and position at every image, timing."""
from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ..evaluation import nees_bounds, nees_orientation_position
from ..evaluation.trajectory import interpolate


@dataclass
class RunSpec:
    """One Monte Carlo run: the simulation and the estimator settings."""

    seed: int
    estimator: str = "smoother"
    trajectory: str = "handheld"
    duration: float = 20.0
    features: int | None = None  # landmarks in view (None: sim.defaults.FEATURES)
    effects_hidden: dict = field(default_factory=dict)
    model_effects: tuple = ()
    initial_values: dict = field(default_factory=dict)
    window: int = 15
    init: str = "sampled"
    options: dict = field(default_factory=dict)


@dataclass
class RunRecord:
    spec: RunSpec
    t_s: np.ndarray
    nees_orientation: np.ndarray
    nees_position: np.ndarray
    ate_m: float
    ate_deg: float
    chi2_per_dof: float
    ms_per_step: float
    effects: dict
    effect_sigmas: dict
    truth: dict
    skipped: dict
    pos_err: np.ndarray  # |p_est − p_true| per image [m], no alignment
    ori_err_deg: np.ndarray  # orientation error angle per image [deg]
    sigma_position: np.ndarray | None = None  # √trace(cov_p) per image [m]
    sigma_orientation_deg: np.ndarray | None = None  # √trace(cov_theta) per image [deg]


def run_one(spec: RunSpec) -> RunRecord:
    """Simulate, estimate and score one run (executed in a worker process)."""
    from ..estimator.model import model_for
    from ..estimator.run import ate_against_groundtruth, run_estimator
    from ..sim.simulate import SimConfig, simulate

    extra = {} if spec.features is None else {"features": spec.features}
    sim = simulate(SimConfig(trajectory=spec.trajectory, duration=spec.duration, seed=spec.seed,
                             effects=spec.effects_hidden, **extra))
    ds = sim.dataset
    model = model_for(ds, spec.model_effects, spec.initial_values)
    res = run_estimator(spec.estimator, ds, model, window=spec.window, init=spec.init, init_seed=spec.seed,
                        **spec.options)
    truth = interpolate(ds.groundtruth, res.t_ns)
    n = nees_orientation_position(res.trajectory(), truth, res.cov_theta, res.cov_p, max_diff_ns=0)
    a = ate_against_groundtruth(res, ds)
    from factors.effects import get_effect

    true_eff = {e: get_effect(e).value(sim.truth, sim.nominal) for e in spec.model_effects}
    from ..evaluation import pose_errors

    pe = pose_errors(res.trajectory(), truth, max_diff_ns=0)
    return RunRecord(spec, (res.t_ns - res.t_ns[0]) * 1e-9, n.orientation, n.position, float(a.rmse_m),
                     float(a.rmse_deg), float(res.chi2_per_dof), float(res.ms_per_step),
                     {k: v for k, v in res.effects.items()}, {k: v for k, v in res.effect_sigmas.items()},
                     true_eff, dict(res.skipped), np.linalg.norm(pe.dp, axis=1),
                     np.degrees(np.linalg.norm(pe.dtheta, axis=1)),
                     np.sqrt(np.trace(res.cov_p, axis1=1, axis2=2)),
                     np.degrees(np.sqrt(np.trace(res.cov_theta, axis1=1, axis2=2))))


def run_many(specs: list[RunSpec], workers: int | None = None, dask_address: str | None = None,
             progress: bool = True) -> list[RunRecord]:
    """Run every spec: on a Dask cluster if ``dask_address``, else on ``workers`` local processes
    (default: every core)."""
    from tqdm import tqdm

    if dask_address:
        from dask.distributed import Client, as_completed  # optional dependency

        with Client(dask_address) as client:
            futures = client.map(run_one, specs, pure=False)
            return [f.result() for f in tqdm(as_completed(futures), total=len(futures), disable=None if progress else True)]
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        return [run_one(s) for s in tqdm(specs, disable=None if progress else True)]
    # "spawn": fresh interpreters that import numpy with the package's one BLAS thread
    # (factors/_threads.py); forked children of a parent that imported numpy first inherit its BLAS
    # threads and oversubscribe the cores (16 filter runs: 108 s forked from such a parent, 12 s spawned).
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(tqdm(pool.map(run_one, specs), total=len(specs), disable=None if progress else True))


def mean_nees(records: list[RunRecord]) -> dict:
    """Mean NEES over runs and time (orientation, position; 3 DoF each) with two-sided 95% bounds
    for the mean over the runs, evaluated per step and averaged over the steps after the first."""
    n = min(len(r.nees_orientation) for r in records)
    ori = np.array([r.nees_orientation[1:n] for r in records])
    pos = np.array([r.nees_position[1:n] for r in records])
    lo, hi = nees_bounds(3, len(records))
    return {"orientation": float(ori.mean()), "position": float(pos.mean()), "bounds": (float(lo), float(hi)),
            "orientation_per_step": ori.mean(axis=0), "position_per_step": pos.mean(axis=0),
            "t_s": records[0].t_s[1:n],
            "fraction_inside_orientation": float(np.mean((ori.mean(0) > lo) & (ori.mean(0) < hi))),
            "fraction_inside_position": float(np.mean((pos.mean(0) > lo) & (pos.mean(0) < hi)))}
