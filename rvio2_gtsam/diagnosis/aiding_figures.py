"""Figures of an aiding sensor's fit (sensors.base.AidingSensor): its residuals at the updated
state over time, per component, one column per fit; and, for the data sets without a camera, the
whitened IMU residuals over time (``{label: FitRecord}``, e.g. before / after)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import timebase
from .figures import pyplot, save_figure

_SCALE = {"m": (100.0, "cm")}  # shown in a readable unit


def aiding_residual_figure(sensor, fits: dict, out_dir: Path, prefix: str = "") -> dict[str, str]:
    """``<sensor>_residuals.png``; returns ``{name: file}`` (nothing when no fit has its residuals)."""
    key = f"{sensor.name}_residuals"
    labels = [k for k, f in fits.items() if key in f.result.extra and len(f.result.extra[key]["t_ns"])]
    if not labels:
        return {}
    plt = pyplot()
    scale, unit = _SCALE.get(sensor.units, (1.0, sensor.units))
    axis_names = "xyz" if sensor.dim == 3 else [str(i) for i in range(sensor.dim)] if sensor.dim > 1 else [""]
    fig, axes = plt.subplots(sensor.dim, len(labels), figsize=(6.5 * len(labels), 2.2 * sensor.dim + 1.0),
                             squeeze=False, sharey="row")
    sigma = None
    for c, lab in enumerate(labels):
        pr = fits[lab].result.extra[key]
        t = timebase.seconds(pr["t_ns"], fits[lab].result)
        r = pr["residual"] * scale
        for i, ax in enumerate(axes[:, c]):
            ax.plot(t, r[:, i], lw=0.5)
            ax.axhline(0.0, color="k", lw=0.5)
            ax.set_ylabel(f"{axis_names[i]} residual [{unit}]".strip(), fontsize=8)
            ax.grid(alpha=0.3)
        rms = np.sqrt(np.mean(r**2))
        mean = ", ".join(f"{m:+.2f}" for m in r.mean(axis=0))
        axes[0, c].set_title(f"{lab}: residual ẑ − z at the estimate (RMS {rms:.2f} {unit}, mean {mean} {unit})", fontsize=9)
        axes[-1, c].set_xlabel(timebase.label(fits[lab].result))
    fig.suptitle(f"Does the {sensor.name} ({sensor.folder}) agree with the estimate? Residual per component over time",
                 fontsize=10)
    return {key: save_figure(fig, Path(out_dir) / f"{prefix}{key}.png")}


def imu_time_figure(fits: dict, out_dir: Path, prefix: str = "") -> dict[str, str]:
    """``imu_residuals_time.png``: the whitened IMU term at the updated state over time."""
    plt = pyplot()
    fig, axes = plt.subplots(3, len(fits), figsize=(6.5 * len(fits), 6.5), squeeze=False, sharey="row")
    for c, (lab, f) in enumerate(fits.items()):
        imu = f.imu
        if len(imu.step) == 0:
            continue
        t = timebase.step_seconds(imu.step, f.result)
        for row, (name, sl) in enumerate((("rotation", slice(0, 3)), ("position", slice(3, 6)), ("velocity", slice(6, 9)))):
            ax = axes[row, c]
            for i in range(3):
                ax.plot(t, imu.residual[:, sl][:, i], lw=0.4, label="xyz"[i])
            ax.set_ylabel(f"{name} [σ]", fontsize=8)
            ax.grid(alpha=0.3)
        w = imu.residual[:, :9]
        axes[0, c].set_title(f"{lab}: whitened IMU residual at the updated state (RMS {np.sqrt(np.mean(w**2)):.2f} σ)",
                             fontsize=9)
        axes[0, c].legend(fontsize=7, loc="upper right")
        axes[-1, c].set_xlabel(timebase.label(f.result))
    fig.suptitle("Is the IMU residual structured in time? Whitened IMU term at the updated state", fontsize=10)
    return {"imu_residuals_time": save_figure(fig, Path(out_dir) / f"{prefix}imu_residuals_time.png")}
