"""Run an estimator on a data set and summarize it against ground truth (CONVENTIONS §6)."""
from __future__ import annotations

from ..errors import UsageError

import json
from pathlib import Path

import numpy as np

from ..evaluation.metrics import ate
from ..evaluation.trajectory import interpolate
from ..types import Dataset
from .model import Model
from .result import EstimatorResult

ESTIMATORS = ("smoother", "filter", "ekf")


def run_estimator(name: str, dataset: Dataset | str | Path, model: Model | None = None, window: int = 15, init: str = "auto",
                  progress: bool = False, **options) -> EstimatorResult:
    """Run ``smoother`` (the GTSAM oracle), ``filter`` (square-root R-VIO2) or ``ekf`` (R-VIO) on
    ``dataset`` (a Dataset or its folder) with ``model`` (a Model; None: the data set's nominal model)."""
    from ..io import as_dataset, check_model

    dataset = as_dataset(dataset)
    if model is None:
        from .model import model_for

        model = model_for(dataset)
    check_model(model)
    if not isinstance(window, int) or window < 2:
        raise UsageError(f"window {window!r}: an integer ≥ 2 (image steps)")
    if name == "smoother":
        from ..smoother.oracle import OracleSmoother

        return OracleSmoother(dataset, model, window, init, **options).run(progress=progress)
    if name in ("filter", "ekf"):
        try:
            from ..filter import run_filter
        except ImportError:
            raise UsageError(f"estimator {name!r} is not available yet; use --estimator smoother") from None
        return run_filter(name, dataset, model, window=window, init=init, progress=progress, **options)
    raise UsageError(f"unknown estimator {name!r} (known: {', '.join(ESTIMATORS)})")


def ate_against_groundtruth(result: EstimatorResult, dataset: Dataset, frame: str = "world"):
    """ATE after position-and-yaw alignment, or None without ground truth. With a position sensor
    the estimate is taken in its world frame W, step by step (EstimatorResult.world_trajectory);
    ``frame="estimator"`` takes the poses in the estimator's own G of each step instead."""
    if dataset.groundtruth is None:
        return None
    truth = interpolate(dataset.groundtruth, result.t_ns)
    if len(truth) < 3:
        return None
    traj = result.world_trajectory() if frame == "world" else result.trajectory()
    return ate(traj, truth, alignment="posyaw", max_diff_ns=0)


def _ate_in_G(result: EstimatorResult, dataset: Dataset):
    """``{"m", "deg"}``: the ATE of the poses in the estimator's own G of each step (with a position
    sensor G drifts against W; ate_m/ate_deg are in W), or None without ground truth."""
    a = ate_against_groundtruth(result, dataset, frame="estimator")
    return None if a is None else {"m": float(a.rmse_m), "deg": float(a.rmse_deg)}


def summary_json(result: EstimatorResult, dataset: Dataset, noise: dict | None = None) -> dict:
    """``summary.json`` of CONVENTIONS §6, plus ``dof``, ``chi2_by_term``, ``skipped``, ``steps``,
    ``residual_rms`` (per term, in its units: px, m; RMS over the residual coordinates at the estimate),
    ``innovation_rms`` (the same at the filters' predictions) and every plugin sensor's own blocks
    (``<sensor>_<block>``: value, σ, meaning; e.g. ``position_frame``, T_WG, factors.position_term)."""
    from ..sensors import AIDING_SENSORS

    blocks = {f"{s.name}_{b}": result.extra[f"{s.name}_{b}"] for s in AIDING_SENSORS for b, _, _ in s.blocks
              if f"{s.name}_{b}" in result.extra}
    from . import coverage
    from ..options_used import options_record

    from .fit_check import failure_reasons

    a = ate_against_groundtruth(result, dataset)
    cam = extra_camera_chi2(result)
    finite = lambda x: None if x is None or not np.isfinite(x) else float(x)  # noqa: E731
    failed = failure_reasons(result)  # a failed fit's σ would pretend a precision it does not have
    return {
        "consistent": not failed,
        **({"inconsistent_because": failed} if failed else {}),
        "estimator": result.estimator,
        "model": list(result.model_effects),
        "chi2_per_dof": finite(result.chi2_per_dof),
        **({"chi2_per_dof_ungated": cam["ungated"], "gated_fraction": cam["gated_fraction"]} if cam else {}),
        "ate_m": None if a is None else float(a.rmse_m),
        "ate_deg": None if a is None else float(a.rmse_deg),
        "ms_per_step": finite(result.ms_per_step),
        "effects": {n: {"value": result.effects[n][-1].tolist(),
                        "sigma": None if failed else result.effect_sigmas[n][-1].tolist(),
                        **({"trustworthy": False} if failed else {}),
                        **({"rate": result.extra["effect_rates"][n]["rate"],
                            "rate_sigma": result.extra["effect_rates"][n]["sigma"]}
                           if n in result.extra.get("effect_rates", {}) else {})}
                    for n in result.model_effects},
        "dof": int(result.dof),
        "chi2_by_term": {k: {"chi2": float(c), "dim": int(d)} for k, (c, d) in result.chi2_by_term.items()},
        "skipped": result.skipped,
        "steps": int(len(result.t_ns)),
        "residual_rms": {k: finite(v) for k, v in result.residual_rms.items()},
        "innovation_rms": {k: finite(v) for k, v in result.innovation_rms.items()},
        **blocks,
        **({"ate_in_G": _ate_in_G(result, dataset)} if "position_frame_per_step" in result.extra else {}),
        **({"relinearized_steps": result.extra["relinearized_steps"]} if "relinearized_steps" in result.extra else {}),
        **({"converged_early": result.extra["converged_early"]} if "converged_early" in result.extra else {}),
        **({"ill_conditioned": result.extra["ill_conditioned"]} if "ill_conditioned" in result.extra else {}),
        **({"zero_velocity_steps": result.extra["zero_velocity_steps"]} if "zero_velocity_steps" in result.extra else {}),
        **({"initialization": result.extra["init_notes"]} if result.extra.get("init_notes") else {}),
        **({"noise": noise} if noise else {}),
        "data_use": coverage.after_run(coverage.before_run(dataset, strict=False), dataset, result.t_ns),
        "tunables": options_record(),  # the tunables that differed from the defaults (--config)
    }


def extra_camera_chi2(result: EstimatorResult) -> dict | None:
    """The filters' χ²/dof over every landmark that reached the gate (ungated: the accepted and the gated
    out, the camera's ``camera_innovations``) with the other terms as they are, and the fraction of
    those landmarks the gate rejected; None when the run recorded no innovations (the smoother)."""
    inn = result.extra.get("camera_innovations")
    if not inn or "camera" not in result.chi2_by_term:
        return None
    w = np.asarray(inn["whitened"], dtype=float)
    cam_chi2, cam_dof = result.chi2_by_term["camera"]
    dof = result.dof - cam_dof + w.size
    chi2 = result.chi2 - cam_chi2 + float(np.sum(w ** 2))
    accepted = np.asarray(inn["accepted"], dtype=bool)
    return {"ungated": float(chi2 / dof) if dof else None,
            "gated_fraction": float(1.0 - accepted.mean()) if accepted.size else 0.0}


def write_run(out_dir: Path, result: EstimatorResult, dataset: Dataset, noise: dict | None = None) -> dict:
    """``trajectory.tum`` + ``summary.json`` (+ ``covariance.csv``; for the smoother
    ``chi2_per_term.png``, each term's χ²/dim over time; with a position sensor also
    ``trajectory_world.tum``, the poses in its world frame W), written atomically."""
    from ..io.tum import write_tum
    from ..outputs import atomic_output_dir

    summary = summary_json(result, dataset, noise)
    with atomic_output_dir(out_dir) as tmp:
        write_tum(tmp / "trajectory.tum", result.trajectory())
        if "position_frame_per_step" in result.extra:  # the same poses in the position sensor's world W
            write_tum(tmp / "trajectory_world.tum", result.world_trajectory())
        cov = np.concatenate([result.cov_theta.reshape(-1, 9), result.cov_p.reshape(-1, 9)], axis=1)
        header = "#timestamp [ns], cov_theta (3x3 row-major, rad^2), cov_p (3x3 row-major, m^2)"
        rows = [f"{t}," + ",".join(repr(float(x)) for x in c) for t, c in zip(result.t_ns, cov)]
        (tmp / "covariance.csv").write_text(header + "\n" + "\n".join(rows) + "\n")
        (tmp / "summary.json").write_text(json.dumps(summary, indent=1))
        if "chi2_terms" in result.extra:  # the smoother: per-term χ² over time with its bounds
            from ..diagnosis.residuals import smoother_chi2_figure

            smoother_chi2_figure(result.extra["chi2_terms"], tmp / "chi2_per_term.png")
    return summary
