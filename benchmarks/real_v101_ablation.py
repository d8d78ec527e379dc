"""Where the error on real data comes from: the square-root filter on EuRoC V1_01 (30 s, gtsam's
eqvio_processed_30s.csv), from the papers' filter with the data set's declared noise to the defaults,
one ingredient at a time, against GTSAM's EqVIO in the same run.

    python benchmarks/real_v101_ablation.py

Writes docs/results/real_v101_ablation.md and real_v101_errors.png (position error over time after
the position-and-yaw alignment of each run). The switches are module constants of the estimators
(trimming: ``schedule.OBSERVATION_GATE``; zero velocity: the rest steps), set here for the study only.
"""
from __future__ import annotations

import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rvio2_gtsam.estimator.schedule as schedule  # noqa: E402
import rvio2_gtsam.filter.driver as driver  # noqa: E402
from rvio2_gtsam.baseline.eqvio import position_ate, run_eqvio  # noqa: E402
from rvio2_gtsam.estimator.model import model_for  # noqa: E402
from rvio2_gtsam.estimator.noise import noise_model  # noqa: E402
from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator  # noqa: E402
from rvio2_gtsam.io import read_dataset  # noqa: E402
from rvio2_gtsam.io.eqvio import import_eqvio, read_eqvio_csv  # noqa: E402
from rvio2_gtsam.studies.report import write_report  # noqa: E402

OUT = Path("docs/results/real_v101_ablation.md")


def run(ds, model, trim: bool, zupt: bool, effects=()):
    gate, rest = schedule.OBSERVATION_GATE, driver.rest_steps
    schedule.OBSERVATION_GATE = schedule.OBSERVATION_GATE if trim else 1.0  # χ²(2) quantile 1: never trims
    if not zupt:
        driver.rest_steps = lambda *a, **k: set()
    try:
        m = model
        for e in effects:
            m = m.with_effect(e)
        res = run_estimator("filter", ds, m)
    finally:
        schedule.OBSERVATION_GATE, driver.rest_steps = gate, rest
    a = ate_against_groundtruth(res, ds)
    return res, a


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        import_eqvio(Path(tmp) / "v101")
        ds = read_dataset(Path(tmp) / "v101")
    declared = model_for(ds)
    measured, noise = noise_model(ds, declared)
    px_only = replace(declared, pixel_noise=measured.pixel_noise)
    both_imu = model_for(ds, imu_noise_scale=noise["imu"]["scale_measured"])
    both_imu = replace(both_imu, pixel_noise=measured.pixel_noise)
    configs = [
        ("R-VIO2's filter, declared noise (1 px, datasheet IMU)", declared, False, False, ()),
        ("+ pixel noise measured", px_only, False, False, ()),
        ("+ sliding track ends trimmed", px_only, True, False, ()),
        ("+ zero velocity at rest", px_only, True, True, ()),
        ("+ gyro noise measured at rest (= the defaults)", measured, True, True, ()),
        ("defaults, accel noise measured at rest applied too", both_imu, True, True, ()),
        ("defaults + radial_distortion (what rvio2 diagnose recommends)", measured, True, True, ("radial_distortion",)),
    ]
    rows, curves = [], {}
    for label, model, trim, zupt, effects in configs:
        res, a = run(ds, model, trim, zupt, effects)
        t = (a.t_ns - a.t_ns[0]) * 1e-9
        curves[label] = (t, np.asarray(a.position_errors_m))
        rest = t < 4.6
        rows.append(f"| {label} | {a.rmse_m:.4f} | {a.rmse_deg:.2f} | "
                    f"{np.sqrt(np.mean(np.square(curves[label][1][rest]))):.4f} | "
                    f"{np.sqrt(np.mean(np.square(curves[label][1][~rest]))):.4f} | {res.chi2_per_dof:.3f} | "
                    f"{res.skipped.get('chi2_gate', 0)} | {res.skipped.get('track_end_outlier', 0)} |")
        print(rows[-1], flush=True)
    eq = run_eqvio(read_eqvio_csv())
    ea = position_ate(eq.t_ns, eq.p, ds.groundtruth)
    te = (ea.t_ns - ea.t_ns[0]) * 1e-9
    ee = np.asarray(ea.position_errors_m)
    rows.append(f"| GTSAM's EqVIO (C++) | {ea.rmse_m:.4f} | – | {np.sqrt(np.mean(ee[te < 4.6] ** 2)):.4f} | "
                f"{np.sqrt(np.mean(ee[te >= 4.6] ** 2)):.4f} | – | – | – |")
    curves["GTSAM's EqVIO (C++)"] = (te, ee)

    from rvio2_gtsam.diagnosis.figures import pyplot, save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.2))
    for label in (configs[0][0], configs[3][0], configs[4][0], "GTSAM's EqVIO (C++)"):
        t, e = curves[label]
        ax.plot(t, 100 * e, lw=1.2, label=label)
    ax.axvspan(0, 4.6, color="0.9", label="at rest (rotors on)")
    ax.set_xlabel("time since the first image [s]")
    ax.set_ylabel("position error after alignment [cm]")
    ax.set_title("EuRoC V1_01, 30 s: where does the filter's error come from?", fontsize=10)
    ax.legend(fontsize=7)
    save_figure(fig, OUT.parent / "real_v101_errors.png")
    px = noise["pixel"]
    lines = ["# Real data ablation: the square-root filter on EuRoC V1_01 (30 s), one ingredient at a time", "",
             "Command: `python benchmarks/real_v101_ablation.py`. Measured noise: pixel σ "
             f"{px['sigma_px']} px; IMU at rest: scales {noise['imu']['scale_measured']} (gyro, accel) of imu0/sensor.yaml. "
             "ATE after position-and-yaw alignment over all frames; the rest is the first 4.6 s.", "",
             "| configuration | ATE [m] | ATE [deg] | RMS at rest [m] | RMS in flight [m] | χ²/dof | landmarks gated | "
             "track ends trimmed |", "|---|---|---|---|---|---|---|---|", *rows, "",
             "![position error over time](real_v101_errors.png)"]
    write_report(OUT, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
