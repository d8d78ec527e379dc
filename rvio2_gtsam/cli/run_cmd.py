"""``rvio2 run DATASET [--estimator smoother|filter|ekf] [--with NAME]... [--calib KALIBR_CAMCHAIN]
--out DIR`` (CONVENTIONS §6): ``trajectory.tum``, ``summary.json`` and ``covariance.csv``
(per image: the 3×3 covariances of orientation and position, the error conventions of
docs/outputs.md)."""
from __future__ import annotations

from ..errors import UsageError

import shlex
import sys
from pathlib import Path

from factors.effects import get_effect
from ..estimator.initialization import INIT_MODES

from .help import HelpFormatter, effects_help, plain
from .options import add_config_argument, add_out_argument, nonnegative, number, positive

# the estimators, the readers and the model are imported where used: this module (its arguments and
# `load`) is also `rvio2 diagnose`'s, which starts its worker processes before those imports


def add_dataset_arguments(p) -> None:
    p.add_argument("dataset", type=Path, help="data set folder (EuRoC ASL layout + cam0/tracks.csv; docs/data_format.md)")
    p.add_argument("--with", dest="effects", action="append", default=[], metavar="NAME",
                   help="add an effect to the model (repeatable; the list below)")
    p.add_argument("--walk", action="append", default=[], metavar="NAME=DENSITY",
                   help="hold an effect as a random walk of DENSITY [its unit/√s] instead of a constant (a drifting "
                        "bias or clock; adds the effect if --with does not; repeatable; docs/effects.md)")
    p.add_argument("--drift", action="append", default=[], metavar="NAME",
                   help="hold an effect as a linear drift at an estimated rate [its unit/s] (a camera clock's ppm, a "
                        "bias ramp; adds the effect if --with does not; repeatable; docs/effects.md)")
    p.add_argument("--calib", type=Path, metavar="CAMCHAIN", help="Kalibr camchain-imucam.yaml replacing cam0/sensor.yaml")
    p.add_argument("--imu-calib", type=Path, metavar="IMU_YAML", help="Kalibr imu.yaml replacing imu0/sensor.yaml")
    p.add_argument("--window", type=number(int, 2), default=15, metavar="N", help="image steps in the window (default 15)")
    p.add_argument("--init", choices=list(INIT_MODES), default="auto",
                   help="auto: at a rest when the data have one, else in motion; rest: from a period at rest "
                        "(gravity, gyro bias; R-VIO's static start); motion: the dynamic initializer over the first "
                        "3 s of images (10 s of positions without a camera; docs/estimators.md); groundtruth: the true "
                        "state of the ground truth; sampled: the truth plus a draw from the prior")
    p.add_argument("--groundtruth", type=Path, metavar="FILE.tum",
                   help="ground truth as a TUM trajectory (IMU poses, IMU clock), replacing state_groundtruth_estimate0")
    p.add_argument("--start", type=nonnegative, default=None, metavar="S",
                   help="use the data from S seconds after the first IMU sample (e.g. a rest period)")
    p.add_argument("--end", type=positive, default=None, metavar="S", help="... up to S seconds after it")
    p.add_argument("--position-noise", type=positive, default=None, metavar="M",
                   help="σ per axis of the position sensor [m] (default: leica0/sensor.yaml position_noise, else 0.005)")
    p.add_argument("--sensor-noise", action="append", default=[], metavar="NAME=SIGMA",
                   help="σ of a plugin sensor (by name or folder: altimeter=0.2, baro0=0.2) in its units, replacing "
                        "its sensor.yaml's (repeatable)")
    p.add_argument("--imu-noise-scale", default=None, metavar="K[,K_A]",
                   help="multiply imu0/sensor.yaml's white-noise densities by K (gyro and accel), or by K (gyro) and "
                        "K_A (accel); random walks kept (default 1)")
    p.add_argument("--pixel-noise", default="auto", metavar="auto|measure|PX",
                   help="σ of each pixel coordinate: auto = cam0/sensor.yaml's pixel_noise if it declares one, else "
                        "measured from the data (robust MAD of the residuals of one filter fit); measure = always "
                        "measured; or a number in px (default auto)")
    p.add_argument("--imu-noise", choices=["auto", "declared"], default="auto",
                   help="auto: white-noise densities measured at the rest the initialization finds (gyro scale "
                        "applied, docs/real_data.md); declared: imu0/sensor.yaml as is (default auto)")
    p.add_argument("--imu-only", action="store_true",
                   help="leave the camera out (IMU and the aiding sensors only); without it a data set whose "
                        "camera gives no usable measurement is refused")
    p.add_argument("--position-lever-arm-from-yaml", action="store_true",
                   help="take leica0/sensor.yaml T_BS as the nominal lever arm (default: nominal zero)")
    add_config_argument(p)
    add_out_argument(p, "output folder (written whole or not at all; only rvio2's own files in it are replaced)")


def load(args):
    """The data set (with a Kalibr calibration if given) and its model holding ``--with`` effects, with the
    noise levels of ``--pixel-noise``/``--imu-noise`` (measured where asked; ``args.noise_report`` says what)."""
    from ..estimator.model import model_for
    from ..io import read_dataset, read_kalibr
    from .simulate_cmd import parse_walk

    for name in [*args.effects, *getattr(args, "drift", [])]:
        get_effect(name)  # UnknownEffect before any work
    walks = dict(parse_walk(w, "--walk") for w in getattr(args, "walk", []))
    for name, density in walks.items():
        if not density > 0:
            raise UsageError(f"--walk {name}={density}: the density must be > 0 (a constant effect is --with {name})")
    ds = read_dataset(args.dataset)
    if ds.camera_sensor is not None and ds.tracks is None:
        ds.tracks = tracks_from_images(ds, args.dataset)
    if args.calib is not None:
        cam, imu = read_kalibr(args.calib, args.imu_calib, rate_hz=ds.camera_sensor.rate_hz if ds.camera_sensor else 0.0)
        ds.camera_sensor = cam
        ds.imu_sensor = imu or ds.imu_sensor
    if getattr(args, "groundtruth", None) is not None:
        from ..io.tum import read_tum

        ds.groundtruth = read_tum(args.groundtruth)
    recording = ds  # the whole recording: its rest measures the IMU noise when the span fitted has none
    if getattr(args, "start", None) is not None or getattr(args, "end", None) is not None:
        from ..estimator.steps import slice_dataset

        ds = slice_dataset(ds, args.start, args.end)
    from ..estimator import coverage

    if getattr(args, "imu_only", False):
        from dataclasses import replace

        ds = replace(ds, camera_sensor=None, images=None, tracks=None)
    args.data_use = coverage.before_run(ds)  # DataError: nothing to use
    for line in coverage.warnings(args.data_use):
        print(f"warning: {line}", file=sys.stderr)
    noise = getattr(args, "position_noise", None)
    if noise is not None and not noise > 0:
        raise UsageError(f"--position-noise {noise}: must be positive")
    sensor_noise = dict(_sensor_noise(text) for text in getattr(args, "sensor_noise", []))
    model = model_for(ds, args.effects, position_lever_arm_from_yaml=getattr(args, "position_lever_arm_from_yaml", False),
                      position_noise=noise, imu_noise_scale=getattr(args, "imu_noise_scale", None),
                      sensor_noise=sensor_noise)
    for name, density in walks.items():
        model = model.with_walk(name, density)
    for name in getattr(args, "drift", []):
        model = model.with_drift(name)
    pixel = getattr(args, "pixel_noise", "auto")
    if pixel not in ("auto", "measure"):
        try:
            pixel = float(pixel)
        except ValueError:
            raise UsageError(f"--pixel-noise {pixel!r}: auto, measure or a number of pixels") from None
        if not pixel > 0:
            raise UsageError(f"--pixel-noise {pixel}: must be positive")
    from ..estimator.noise import noise_model

    model, args.noise_report = noise_model(ds, model, pixel, getattr(args, "imu_noise", "auto"),
                                           window=getattr(args, "window", 15), init=getattr(args, "init", "auto"),
                                           recording=recording)
    for line in noise_lines(args.noise_report):
        print(line, file=sys.stderr)
    return ds, model


def dataset_options(args) -> list[str]:
    """The data set options of ``args`` that change a fit (``add_dataset_arguments``), as given: what a
    printed ``next:`` command repeats so that it fits the same data the same way."""
    out = []
    for flag, attr, default in (("--calib", "calib", None), ("--imu-calib", "imu_calib", None), ("--window", "window", 15),
                                ("--init", "init", "auto"), ("--groundtruth", "groundtruth", None),
                                ("--start", "start", None), ("--end", "end", None),
                                ("--position-noise", "position_noise", None), ("--imu-noise-scale", "imu_noise_scale", None),
                                ("--imu-noise", "imu_noise", "auto")):
        v = getattr(args, attr, default)
        if v is not None and v != default:
            out.append(f"{flag} {shlex.quote(str(v))}")
    out += [f"--sensor-noise {shlex.quote(s)}" for s in getattr(args, "sensor_noise", [])]
    if getattr(args, "position_lever_arm_from_yaml", False):
        out.append("--position-lever-arm-from-yaml")
    return out


def pixel_noise_measured(args) -> bool:
    """Whether ``load`` measured the pixel σ (``args.noise_report``), rather than taking a declared or given one."""
    src = str(((getattr(args, "noise_report", None) or {}).get("pixel") or {}).get("source", ""))
    return bool(src) and not (src.startswith("declared") or src.startswith("given"))


def _sensor_noise(text: str) -> tuple[str, float]:
    """``NAME=SIGMA`` (a plugin sensor's name or folder) to ``(name, σ)``; ValueError naming the problem."""
    from ..sensors import AidingSensor, get_sensor

    name, sep, value = text.partition("=")
    sensor = get_sensor(name.strip())  # UnknownSensor naming the known ones
    if not sep or not isinstance(sensor, AidingSensor):
        raise UsageError(f"--sensor-noise {text!r}: expected NAME=SIGMA with NAME a plugin sensor (position, altimeter, …)")
    try:
        sigma = float(value)
    except ValueError:
        raise UsageError(f"--sensor-noise {text!r}: SIGMA must be a number [{sensor.units}]") from None
    if not (sigma > 0 and sigma < float("inf")):
        raise UsageError(f"--sensor-noise {text!r}: SIGMA must be positive and finite")
    return sensor.name, sigma


def tracks_from_images(ds, root):
    """A camera data set without cam0/tracks.csv: run the front end (``rvio2 track``) on its images and
    cache the tracks in cam0/tracks.csv (said on stderr); DataError when it has no images either."""
    from ..errors import DataError
    from ..frontend import image_paths, track_images
    from ..io import write_tracks
    from ..io.euroc import mav0_folder

    mav0 = mav0_folder(root)
    try:
        paths = image_paths(ds, mav0)
    except DataError as err:
        raise DataError(mav0 / "cam0" / "tracks.csv", f"file not found, and no images to track ({err}): "
                        "give the tracks, or the images for the front end (rvio2 track)") from None
    print(f"no cam0/tracks.csv: tracking {len(paths)} images with the front end (rvio2 track)", file=sys.stderr)
    tracks = track_images(list(zip(ds.images.t_ns.tolist(), paths)), ds.camera_sensor)
    try:
        write_tracks(mav0 / "cam0" / "tracks.csv", tracks)
        print(f"tracks cached in {mav0 / 'cam0' / 'tracks.csv'}", file=sys.stderr)
    except OSError as err:
        print(f"tracks not cached ({err.strerror}: {mav0 / 'cam0'})", file=sys.stderr)
    return tracks


def noise_lines(report: dict) -> list[str]:
    """The noise levels used, one line each, for the terminal."""
    out = []
    px = report.get("pixel")
    if px:
        line = f"pixel noise: {px['sigma_px']:.3g} px ({px['source']}"
        if px.get("outlier_fraction") is not None:
            line += (f"; beyond 3σ: {100 * px['outlier_fraction']:.1f} % of pixel residuals, "
                     f"{100 * px['tail_fraction']:.1f} % of landmark innovations; Gaussian 0.3 %")
        out.append(line + ")")
    imu = report.get("imu")
    if imu and "gyro_density" in imu:
        out.append(f"IMU noise at rest ({imu['rest_s']:.1f} s, {1e3 * imu['interval_s']:.0f} ms means): gyro "
                   f"{imu['gyro_density']:.2g} rad/s/√Hz, accel {imu['accel_density']:.2g} m/s²/√Hz = "
                   f"{imu['scale_measured'][0]:.2g}×, {imu['scale_measured'][1]:.2g}× imu0/sensor.yaml; "
                   f"applied {imu['scale_applied'][0]:.2g}×, {imu['scale_applied'][1]:.2g}×"
                   + ("" if imu["source"] == "measured at rest" else f" ({imu['source']})"))
    return out


def add_parser(sub) -> None:
    from ..estimator.run import ESTIMATORS

    p = sub.add_parser("run", help="run an estimator on a data set", description=plain(__doc__), epilog=effects_help(values=False),
                       formatter_class=HelpFormatter)
    p.add_argument("--estimator", choices=ESTIMATORS, default="smoother",
                   help="smoother: GTSAM fixed-lag smoother (the information-form oracle); filter: R-VIO2's "
                        "square-root filter; ekf: R-VIO's covariance EKF")
    p.add_argument("--iterations", type=number(int, 0), default=0, metavar="N",
                   help="filter/ekf: re-linearizations of every update (default 0)")
    p.add_argument("--no-adaptive", action="store_true",
                   help="filter/ekf: never iterate large updates (with --iterations 0: exactly the papers' filters; "
                        "docs/estimators.md)")
    p.add_argument("--relinearize-relative", type=nonnegative, default=None, metavar="C",
                   help="filter/ekf: iterate a large update only when its correction also exceeds C times its "
                        "expectation under the linear model (default: off, the absolute threshold alone; "
                        "docs/estimators.md)")
    p.add_argument("--float32", action="store_true", help="filter/ekf: float32 linear algebra (as R-VIO2 runs)")
    p.add_argument("--allow-inconsistent", action="store_true",
                   help="exit 0 even when the fit failed (a term's χ²/dof far above 1; summary.json still says "
                        "\"consistent\": false; docs/estimators.md)")
    add_dataset_arguments(p)


def run(args) -> int:
    options = {}
    if args.estimator != "smoother":  # the options are checked before the data are read
        import numpy as np

        options = {"iterations": args.iterations, "dtype": np.float32 if args.float32 else np.float64}
        if args.no_adaptive:
            options["relinearize_above"] = None
        if args.relinearize_relative is not None:
            if not args.relinearize_relative >= 0:
                raise UsageError(f"--relinearize-relative {args.relinearize_relative:g}: must be ≥ 0")
            options["relinearize_relative"] = args.relinearize_relative
    elif args.iterations or args.float32 or args.no_adaptive or args.relinearize_relative is not None:
        raise UsageError("--iterations, --no-adaptive, --relinearize-relative and --float32 apply to "
                         "--estimator filter|ekf only")
    from ..estimator.run import run_estimator, write_run

    ds, model = load(args)
    result = run_estimator(args.estimator, ds, model, window=args.window, init=args.init, progress=True, **options)
    for note in result.extra.get("init_notes", []):
        print(f"init: {note}", file=sys.stderr)
    from ..estimator import coverage

    coverage.check_camera_used(ds, result)
    summary = write_run(args.out, result, ds, noise=getattr(args, "noise_report", None))
    from ..estimator import coverage

    before = set(coverage.warnings(args.data_use))
    for line in coverage.warnings(summary["data_use"]):
        if line not in before:  # said before the run already
            print(f"warning: {line}", file=sys.stderr)
    print("\n".join(run_lines(summary)))
    print(f"wrote {args.out}/trajectory.tum, summary.json and covariance.csv")
    return fit_failed_status(summary, args)


FIT_FAILED_STATUS = 4  # the exit code of a run whose fit failed (estimator/fit_check.py)


def fit_failed_status(summary: dict, args) -> int:
    """0, or after a warning per reason FIT_FAILED_STATUS when the fit failed, unless ``--allow-inconsistent``."""
    if summary.get("consistent", True):
        return 0
    for reason in summary["inconsistent_because"]:
        print(f"warning: the fit failed: {reason}; its effect estimates are not trustworthy "
              "(summary.json: \"consistent\": false)", file=sys.stderr)
    if getattr(args, "allow_inconsistent", False):
        return 0
    print(f"exit status {FIT_FAILED_STATUS}: the fit failed (--allow-inconsistent to accept it)", file=sys.stderr)
    return FIT_FAILED_STATUS


def run_lines(summary: dict) -> list[str]:
    """What ``rvio2 run`` prints: the fit's χ²/dof (gated, and ungated where the filter recorded every
    landmark), the ATE, the time per step and each estimated effect ±1σ (and its rate, when drifting)."""
    from ..diagnosis.words import fmt_pm

    chi2 = summary.get("chi2_per_dof")
    line = f"{summary['estimator']}: χ²/dof {'n/a' if chi2 is None else f'{chi2:.3f}'}"
    if summary.get("chi2_per_dof_ungated") is not None:
        line += (f" over the landmarks the gate accepted; {summary['chi2_per_dof_ungated']:.3f} over all "
                 f"({100 * summary['gated_fraction']:.1f} % gated out)")
    lines = [line]
    if summary.get("ate_m") is not None:
        lines.append(f"ATE {100 * summary['ate_m']:.2f} cm, {summary['ate_deg']:.2f}° (aligned in position and yaw)")
    if summary.get("ms_per_step") is not None:
        lines.append(f"{summary['steps']} steps, {summary['ms_per_step']:.1f} ms/step")
    for name, e in summary.get("effects", {}).items():
        unit = get_effect(name).units
        if e.get("trustworthy") is False:
            lines.append(f"{name} = {', '.join(f'{v:.4g}' for v in e['value'])} {unit} (not trustworthy: the fit failed)")
            continue
        lines.append(f"{name} = {', '.join(fmt_pm(v, s) for v, s in zip(e['value'], e['sigma']))} {unit} (±1σ)"
                     + (f", drifting {', '.join(fmt_pm(v, s) for v, s in zip(e['rate'], e['rate_sigma']))} {unit}/s"
                        if "rate" in e else ""))
    return lines
