"""Figures of a position sensor's fit (docs/adding_a_sensor.md): the position residuals over time
(at the updated state, per axis of the sensor's frame W) and the whitened IMU residuals over time,
one column per fit (``{label: FitRecord}``, e.g. before / after)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .figures import pyplot, save_figure


def position_figures(fits: dict, out_dir: Path, prefix: str = "") -> dict[str, str]:
    """``position_residuals.png`` and ``imu_residuals_time.png``; returns ``{name: file}``."""
    plt = pyplot()
    out_dir = Path(out_dir)
    labels = [k for k, f in fits.items() if "position_residuals" in f.result.extra]
    files = {}
    fig, axes = plt.subplots(3, len(labels), figsize=(6.5 * len(labels), 6.5), squeeze=False, sharey="row")
    for c, lab in enumerate(labels):
        pr = fits[lab].result.extra["position_residuals"]
        if len(pr["t_ns"]) == 0:
            continue
        t = (pr["t_ns"] - pr["t_ns"][0]) * 1e-9
        r = pr["residual_m"] * 100.0
        for i, ax in enumerate(axes[:, c]):
            ax.plot(t, r[:, i], lw=0.5)
            ax.set_ylabel(f"{'xyz'[i]} residual [cm]", fontsize=8)
            ax.grid(alpha=0.3)
        rms = np.sqrt(np.mean(r**2))
        axes[0, c].set_title(f"{lab}: position residual ẑ − z at the estimate (RMS {rms:.2f} cm)", fontsize=9)
        axes[-1, c].set_xlabel("time since the first position measurement [s]")
    fig.suptitle("Does the position sensor agree with the estimate? Residual per axis of its frame over time", fontsize=10)
    files["position_residuals"] = save_figure(fig, out_dir / f"{prefix}position_residuals.png")

    fig, axes = plt.subplots(3, len(fits), figsize=(6.5 * len(fits), 6.5), squeeze=False, sharey="row")
    for c, (lab, f) in enumerate(fits.items()):
        imu = f.imu
        if len(imu.step) == 0:
            continue
        t = (f.result.t_ns[np.clip(imu.step - imu.step[0] + 1, 0, len(f.result.t_ns) - 1)] - f.result.t_ns[0]) * 1e-9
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
        axes[-1, c].set_xlabel("time since the first update [s]")
    fig.suptitle("Is the IMU residual structured in time? Whitened IMU term at the updated state", fontsize=10)
    files["imu_residuals_time"] = save_figure(fig, out_dir / f"{prefix}imu_residuals_time.png")
    return files
