"""The hand-written robocentric filters: R-VIO2's square-root filter and R-VIO's covariance EKF."""
from __future__ import annotations


def run_filter(name: str, dataset, model, window: int = 15, init: str = "auto", progress: bool = False, **options):
    """``name`` = ``"filter"`` (square-root, R-VIO2) or ``"ekf"`` (covariance form, R-VIO)."""
    if name == "filter":
        from .srf import run_srf

        return run_srf(dataset, model, window, init, progress=progress, **options)
    if name == "ekf":
        from .ekf import run_ekf

        return run_ekf(dataset, model, window=window, init=init, progress=progress, **options)
    raise ValueError(f"unknown filter {name!r}")
