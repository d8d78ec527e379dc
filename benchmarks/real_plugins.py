"""The plugin sensors and drifting effects on a real recording: EuRoC V1_01 (gtsam's eqvio_processed_30s.csv: real IMU, real feature
tracks, the packaged Vicon ground truth), with effects hidden in it that the model does not know.

1. **An altimeter with a bias**: a barometer channel ``baro0`` made from the real trajectory's height
   (the Vicon ground truth, IMU clock) zeroed where the estimator starts, plus a 0.5 m bias and
   white noise σ = 0.1 m at 20 Hz (the heights are synthetic, the motion, IMU and tracks real).
   Diagnosed: is ``altimeter_bias`` named first, its estimate within 3σ, constant?
2. **A drifting camera clock**: the real image and track stamps shifted by ``−δ(t)``, δ = 200 ppm × t
   (exact: a real image taken at IMU time ``t_stamp + t_d`` now carries a stamp that says
   ``t_d + δ(t)``); diagnosed with ``time_offset`` held, as the unmodified data: drifting, constant?

    python benchmarks/real_plugins.py [--duration S] [--workers N]

Writes docs/results/real_plugins.md.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "real_plugins.md"
BIAS_M, NOISE_M, RATE_HZ, PPM = 0.5, 0.1, 20.0, 200e-6


def v101(duration: float):
    from rvio2_gtsam.estimator.steps import slice_dataset
    from rvio2_gtsam.io.eqvio import eqvio_dataset, read_eqvio_csv

    return slice_dataset(eqvio_dataset(read_eqvio_csv()), 0.0, duration)


def with_barometer(ds, rng):
    """``ds`` plus baro0: the ground truth's height at 20 Hz relative to the estimators' first step
    (rest initialization), + BIAS_M + N(0, NOISE_M²)."""
    from rvio2_gtsam.calibration import calibration_from_sensors
    from rvio2_gtsam.estimator.initialization import initialize
    from rvio2_gtsam.sensors.altimeter.io import AltimeterConfig
    from rvio2_gtsam.types import SensorRecording, StampedSeries

    gt = ds.groundtruth
    calib = calibration_from_sensors(ds.camera_sensor, ds.imu_sensor)
    init = initialize("rest", ds, calib)
    t_start = int(ds.images.t_ns[init.k0]) + int(round(calib.t_d * 1e9))
    t = np.arange(max(gt.t_ns[0], ds.imu.t_ns[0]), min(gt.t_ns[-1], ds.imu.t_ns[-1]), int(1e9 / RATE_HZ), dtype=np.int64)
    z = np.interp(t, gt.t_ns, gt.p[:, 2]) - np.interp(t_start, gt.t_ns, gt.p[:, 2])
    h = z + BIAS_M + NOISE_M * rng.standard_normal(len(t))
    out = replace(ds, aiding=dict(ds.aiding))
    out.aiding["altimeter"] = SensorRecording(AltimeterConfig(height_noise=NOISE_M), StampedSeries(t, h.reshape(-1, 1)))
    return out, init


def with_drifting_clock(ds):
    """The image and track stamps shifted by −200 ppm × (t − t_first image)."""
    from rvio2_gtsam.types import ImageStamps, Tracks

    t0 = int(ds.images.t_ns[0])
    shift = lambda t: np.round(PPM * (t - t0)).astype(np.int64)  # noqa: E731  (ns: 200e-6 × ns)
    images = ImageStamps(ds.images.t_ns - shift(ds.images.t_ns), list(ds.images.filenames))
    tracks = Tracks(ds.tracks.t_ns - shift(ds.tracks.t_ns), ds.tracks.feature_id.copy(), ds.tracks.uv.copy())
    return replace(ds, images=images, tracks=tracks)


def diagnosed(ds, effects, workers):
    from rvio2_gtsam.diagnosis.report import diagnose
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.noise import noise_model

    model, _ = noise_model(ds, model_for(ds, effects), "auto", "auto")
    t = time.perf_counter()
    d = diagnose(ds, model, workers=workers, truth={})
    return d, time.perf_counter() - t


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--workers", type=int, default=None)
    args = p.parse_args(argv)
    rng = np.random.default_rng(0)
    base = v101(args.duration)
    cmd = f"python benchmarks/real_plugins.py --duration {args.duration:g}"
    lines = ["# Plugins and drifting effects on a real recording (EuRoC V1_01)", "",
             f"`{cmd}`: gtsam's `eqvio_processed_30s.csv` (real IMU, real tracks), first {args.duration:g} s, "
             "filter, rest initialization, noise measured (`--pixel-noise auto --imu-noise auto`).", ""]

    # 1. the altimeter
    ds, init = with_barometer(base, rng)
    d, sec = diagnosed(ds, [], args.workers)
    tests = d.candidates.tests
    first = tests[0]
    alt = next(t for t in tests if t.name == "altimeter_bias")
    drift = {t.name: t for t in d.drift}
    lines += ["## 1. A barometer with a 0.5 m bias", "",
              f"`baro0` from the Vicon height (zeroed at the estimators' first step, image {init.k0}), + {BIAS_M} m, "
              f"σ {NOISE_M} m, {RATE_HZ:g} Hz: {len(ds.aiding['altimeter'].measurements)} heights. Diagnosed in {sec:.0f} s.", "",
              "| | |", "|---|---|",
              f"| verdict | {d.candidates.verdict} |",
              f"| ranked first | {first.name} (Wald χ² {first.statistic:.3g}) |",
              f"| altimeter_bias | {alt.estimate[0]:.4f} ± {alt.sigma[0]:.4f} m (truth {BIAS_M}: "
              f"{(alt.estimate[0] - BIAS_M) / alt.sigma[0]:+.2f} σ), {'recommended' if alt.recommended else 'finding' if alt.finding else 'not a finding'} |",
              f"| χ²/dof ungated, base → refit | {d.base.chi2_per_dof_ungated:.3f} → {alt.chi2_per_dof_ungated:.3f} |",
              f"| drift test | {drift['altimeter_bias'].words if 'altimeter_bias' in drift else '–'} |", ""]
    print("\n".join(lines[-10:]), flush=True)

    # 2. the drifting clock, against the unmodified data, time_offset held
    lines += ["## 2. A camera clock drifting 200 ppm", "",
              "`time_offset` held as a constant (`--with time_offset`); the drift test of the diagnosis "
              "(docs/diagnosis.md, constant or drifting):", "",
              "| data | held time_offset (base fit) | drift test | s |", "|---|---|---|---:|"]
    for label, data in (("V1_01 as recorded", base), ("V1_01, stamps drifting 200 ppm", with_drifting_clock(base))):
        d, sec = diagnosed(data, ["time_offset"], args.workers)
        res = d.base.result
        td, sd = res.effects["time_offset"][-1, 0], res.effect_sigmas["time_offset"][-1, 0]
        t = next(x for x in d.drift if x.name == "time_offset")
        lines.append(f"| {label} | {1e3 * td:.2f} ± {1e3 * sd:.2f} ms | {t.words} (gains {', '.join(f'{g:.1f}' for g in t.gains)}) | {sec:.0f} |")
        print(lines[-1], flush=True)
    lines += ["", f"The drift over the {args.duration:g} s is {1e3 * PPM * args.duration:.1f} ms."]
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
