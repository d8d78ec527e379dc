"""Every tunable of the front end, the initialization, the noise measurement, the filters, the smoother, the
position sensor and the diagnosis, in one place: one frozen dataclass per part, each field with its unit and
a one-line reason (R-VIO2 keeps its tunables in one commented YAML; OpenVINS in one options struct per
module).

Each field names the module constant the code reads (``binds``: ``"module:NAME"``); its default is that
constant's value as the module defines it, next to the code that uses it and the measurement that chose it.
:func:`apply` rebinds those constants for a run (``--config FILE.yaml``: :func:`from_yaml`), in this process
and in the diagnosis's worker processes (diagnosis/pool.py), and :func:`current` says what is in force;
summary.json and diagnosis.json record it (``tunables``: the fields that differ from the defaults). ``rvio2 config`` prints :func:`to_yaml` of the defaults: a file that gives the same
results as no file.

The front end's settings are its own dataclass (rvio2_gtsam/frontend/tracker.py ``TrackerParams``), held here
as the ``frontend`` group.
"""
from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass, field, fields
from pathlib import Path

from .errors import DataError


def _module_value(binds: str):
    module, name = binds.split(":")
    return getattr(importlib.import_module(module), name)


def tunable(binds: str, unit: str, why: str):
    """A field whose default is the constant ``binds`` (``"module:NAME"``) names, with its unit and reason."""
    return field(default=_module_value(binds), metadata={"binds": binds, "unit": unit, "why": why})


@dataclass(frozen=True)
class InitializationOptions:
    """The rest initialization (estimator/initialization.py; R-VIO2's INI block, OpenVINS's static initializer)."""

    rest_s: float = tunable("rvio2_gtsam.estimator.initialization:REST_S", "s", "the shortest rest period used")
    window_s: float = tunable("rvio2_gtsam.estimator.initialization:WINDOW_S", "s", "sliding window of the motion tests")
    hop_s: float = tunable("rvio2_gtsam.estimator.initialization:HOP_S", "s", "step between windows")
    max_rotation_deg: float = tunable("rvio2_gtsam.estimator.initialization:MAX_ROTATION_DEG", "deg",
                                      "max |∫(ω − ω̄) dt| in a window at rest")
    max_tilt_deg: float = tunable("rvio2_gtsam.estimator.initialization:MAX_TILT_DEG", "deg",
                                  "angle between the mean accel of a window's first and last quarter at rest")
    max_displacement_m: float = tunable("rvio2_gtsam.estimator.initialization:MAX_DISPLACEMENT_M", "m",
                                        "max |∬(a − ā)| in a window at rest (R-VIO2 INI.nLengthThrd)")
    onset_margin_s: float = tunable("rvio2_gtsam.estimator.initialization:ONSET_MARGIN_S", "s",
                                    "dropped before the first moving window (OpenVINS: the newest half window)")
    average_s: float = tunable("rvio2_gtsam.estimator.initialization:AVERAGE_S", "s",
                               "at most this much of the rest, from its start, is averaged")
    max_rest_pixels: float = tunable("rvio2_gtsam.estimator.initialization:MAX_REST_PIXELS", "px",
                                     "median track displacement across a rest")
    max_rest_position_m: float = tunable("rvio2_gtsam.estimator.initialization:MAX_REST_POSITION_M", "m",
                                         "position sensor displacement across a rest")
    bias_range_gyro: float = tunable("rvio2_gtsam.estimator.initialization:BIAS_RANGE_GYRO", "rad/s",
                                     "prior σ of a gyro bias no data can tell: the sensor's bias range")
    bias_range_accel: float = tunable("rvio2_gtsam.estimator.initialization:BIAS_RANGE_ACCEL", "m/s²",
                                      "prior σ of an accel bias no data can tell (≈ 50 mg, consumer MEMS zero-g)")


@dataclass(frozen=True)
class MotionInitOptions:
    """The initialization in motion (estimator/motion_init.py; OpenVINS's dynamic initializer) and its sensors'
    parts (sensors/camera/motion_start.py, sensors/position/motion_start.py)."""

    window_s: float = tunable("rvio2_gtsam.estimator.motion_init:WINDOW_S", "s", "seconds of images the initializer uses")
    position_window_s: float = tunable("rvio2_gtsam.estimator.motion_init:POSITION_WINDOW_S", "s",
                                       "seconds of position measurements without a camera")
    keyframes: int = tunable("rvio2_gtsam.estimator.motion_init:KEYFRAMES", "", "keyframes across the window (camera)")
    position_keyframes: int = tunable("rvio2_gtsam.estimator.motion_init:POSITION_KEYFRAMES", "",
                                      "keyframes across the window without a camera")
    imu_margin_s: float = tunable("rvio2_gtsam.estimator.motion_init:IMU_MARGIN_S", "s",
                                  "IMU kept around the keyframes for the batch")
    batch_features: int = tunable("rvio2_gtsam.estimator.motion_init:BATCH_FEATURES", "",
                                  "the longest tracks the batch keeps")
    max_tilt_sigma_deg: float = tunable("rvio2_gtsam.estimator.motion_init:MAX_TILT_SIGMA_DEG", "deg",
                                        "refused above: gravity's direction is not determined")
    max_velocity_sigma: float = tunable("rvio2_gtsam.estimator.motion_init:MAX_VELOCITY_SIGMA", "m/s",
                                        "refused above: the velocity is not determined")
    max_chi2_dof: float = tunable("rvio2_gtsam.estimator.motion_init:MAX_CHI2_DOF", "",
                                  "refused above: the batch does not fit the window")
    growth: tuple = tunable("rvio2_gtsam.estimator.motion_init:GROWTH", "",
                            "the camera's window, × window_s, while the start has not settled")
    settled_tilt_sigma_deg: float = tunable("rvio2_gtsam.estimator.motion_init:SETTLED_TILT_SIGMA_DEG", "deg",
                                            "the window stops growing when gravity's direction σ is below this")
    settled_velocity_sigma: float = tunable("rvio2_gtsam.estimator.motion_init:SETTLED_VELOCITY_SIGMA", "m/s",
                                            "... and the velocity's σ below this")
    min_sightings: int = tunable("rvio2_gtsam.sensors.camera.motion_start:MIN_SIGHTINGS", "",
                                 "keyframes a feature must be seen in for the linear system")
    max_features: int = tunable("rvio2_gtsam.sensors.camera.motion_start:MAX_FEATURES", "",
                                "the longest-tracked features of the linear system")
    min_pair_points: int = tunable("rvio2_gtsam.sensors.camera.motion_start:MIN_PAIR_POINTS", "",
                                   "points an essential matrix between two keyframes needs")
    ransac_px: float = tunable("rvio2_gtsam.sensors.camera.motion_start:RANSAC_PX", "px",
                               "the essential matrix's RANSAC threshold")
    pair_span: int = tunable("rvio2_gtsam.sensors.camera.motion_start:PAIR_SPAN", "",
                             "keyframe pairs up to this many keyframes apart enter the gyro bias fit")
    scales: tuple = tunable("rvio2_gtsam.sensors.camera.motion_start:SCALES", "",
                            "the scales the reprojection refinement starts the linear solution at")
    prior_scale_m: float = tunable("rvio2_gtsam.sensors.position.motion_start:PRIOR_SCALE_M", "m",
                                   "the biases' prior rows weighted as positions of this σ")
    min_spread_m: float = tunable("rvio2_gtsam.sensors.position.motion_start:MIN_SPREAD_M", "m",
                                  "the positions must spread this much about a uniform motion")


@dataclass(frozen=True)
class FitCheckOptions:
    """When a fit has failed (estimator/fit_check.py)."""

    failed_chi2_dof: float = tunable("rvio2_gtsam.estimator.fit_check:FAILED_CHI2_DOF", "",
                                     "a term's χ²/dof above this: the fit failed")
    min_dof: int = tunable("rvio2_gtsam.estimator.fit_check:MIN_DOF", "", "terms with fewer dimensions are not judged")
    max_gated_fraction: float = tunable("rvio2_gtsam.estimator.fit_check:MAX_GATED_FRACTION", "",
                                        "more landmarks gated out than this share: the fit failed")


@dataclass(frozen=True)
class NoiseOptions:
    """Measuring the noise on the data (estimator/noise.py)."""

    probe_pixel_noise: float = tunable("rvio2_gtsam.estimator.noise:PROBE_PIXEL_NOISE", "px",
                                       "the σ of the measuring fit (at least the declared one): a loose gate")
    pixel_span_s: float = tunable("rvio2_gtsam.estimator.noise:PIXEL_SPAN_S", "s",
                                  "data used to measure the pixel noise, after the first image")
    min_pixel_noise: float = tunable("rvio2_gtsam.estimator.noise:MIN_PIXEL_NOISE", "px",
                                     "below a twentieth of a pixel a measured σ is a tracker artefact")
    imu_test_p: float = tunable("rvio2_gtsam.estimator.noise:IMU_TEST_P", "",
                                "the declared IMU density stays unless a χ² test of the rest variance rejects it at this level")
    tail_sigmas: float = tunable("rvio2_gtsam.estimator.noise:TAIL_SIGMAS", "σ",
                                 "innovations beyond this are the tails of the σ measurement")


@dataclass(frozen=True)
class FilterOptions:
    """The square-root filter and the EKF (filter/), with the camera rules they share with the oracle."""

    gate_probability: float = tunable("rvio2_gtsam.sensors.camera:GATE_PROBABILITY", "",
                                      "χ² quantile of a landmark's projected innovation: above it the landmark is gated out")
    observation_gate: float = tunable("rvio2_gtsam.estimator.schedule:OBSERVATION_GATE", "",
                                      "χ²(2) quantile: an end observation of a track beyond it is dropped")
    min_trimmed_observations: int = tunable("rvio2_gtsam.estimator.schedule:MIN_TRIMMED_OBSERVATIONS", "observations",
                                            "a track is not trimmed below this many observations")
    min_parallax_deg: float = tunable("factors.camera_term:MIN_PARALLAX_DEG", "deg",
                                      "a landmark whose rays span less is not triangulated")
    relinearize_above: float = tunable("rvio2_gtsam.filter.driver:RELINEARIZE_ABOVE", "",
                                       "an update whose correction δxᵀP⁻¹δx exceeds this is iterated")
    adaptive_iterations: int = tunable("rvio2_gtsam.filter.driver:ADAPTIVE_ITERATIONS", "iterations",
                                       "Gauss–Newton steps of an iterated update")
    converged_decrement: float = tunable("rvio2_gtsam.filter.driver:CONVERGED_DECREMENT", "",
                                         "the iterations stop once a step's δᵀP⁺⁻¹δ is below this (10 % of σ)")
    zero_velocity_sigma: float = tunable("factors.zero_velocity:ZERO_VELOCITY_SIGMA", "m/s",
                                         "σ of the zero-velocity update at rest")
    rate_prior_seconds: float = tunable("factors.effects:RATE_PRIOR_SECONDS", "s",
                                        "a linear drift's rate prior: one prior σ of its effect over this long")
    gravity_magnitude_sigma: float = tunable("factors.gravity_magnitude:GRAVITY_MAGNITUDE_SIGMA", "m/s²",
                                             "local gravity's spread about 9.81 (with accel_intrinsics free)")


@dataclass(frozen=True)
class SmootherOptions:
    """The GTSAM fixed-lag smoother, the oracle (smoother/, sensors/camera/smoother_part.py)."""

    chi2_gate: float = tunable("rvio2_gtsam.sensors.camera.smoother_part:CHI2_GATE", "",
                               "a landmark whose triangulated residual exceeds this χ² quantile is rejected")
    inverse_depth_prior_sigma: float = tunable("rvio2_gtsam.sensors.camera.smoother_part:INVERSE_DEPTH_PRIOR_SIGMA",
                                               "1/m", "a weak prior on each landmark's ρ (a far landmark stays determined)")
    linear_drift_sigma: float = tunable("rvio2_gtsam.smoother.oracle:LINEAR_DRIFT_SIGMA", "prior σ",
                                        "a linear drift's step as an equality up to this")
    composition_sigma: tuple = tunable("rvio2_gtsam.smoother.oracle:COMPOSITION_SIGMA", "rad, m, m/s²",
                                       "the composition as an equality up to these")
    unconstrained_variance: float = tunable("rvio2_gtsam.smoother.marginals:UNCONSTRAINED_VARIANCE", "",
                                            "variance reported along a direction with no information")


@dataclass(frozen=True)
class PositionOptions:
    """The position sensor's frame alignment (sensors/position/frame.py)."""

    frame_sigma: tuple = tunable("rvio2_gtsam.sensors.position.frame:FRAME_SIGMA", "rad, m",
                                 "prior σ of [ψ, t] around the initialization")
    motion_onset_m: float = tunable("rvio2_gtsam.sensors.position.frame:MOTION_ONSET_M", "m",
                                    "displacement from the first measurement at which the sensor sees motion")
    align_max_s: float = tunable("rvio2_gtsam.sensors.position.frame:ALIGN_MAX_S", "s",
                                 "seconds of motion after its onset used to fit the yaw")
    align_grid_s: float = tunable("rvio2_gtsam.sensors.position.frame:ALIGN_GRID_S", "s",
                                  "the grid both accelerations are compared on")
    smooth_s: float = tunable("rvio2_gtsam.sensors.position.frame:SMOOTH_S", "s",
                              "Savitzky–Golay window of the accelerations")


@dataclass(frozen=True)
class DiagnosisOptions:
    """The diagnosis's decision rules (diagnosis/, docs/diagnosis.md)."""

    alpha: float = tunable("rvio2_gtsam.diagnosis.effect_tests:ALPHA", "", "family-wise false-alarm probability")
    observable_ratio: float = tunable("rvio2_gtsam.diagnosis.effect_tests:OBSERVABLE_RATIO", "",
                                      "σ_post/σ_prior below this on every component = informed by the data")
    plausible_prior_sigmas: float = tunable("rvio2_gtsam.diagnosis.effect_tests:PLAUSIBLE_PRIOR_SIGMAS", "prior σ",
                                            "an estimate farther than this from nominal is implausible")
    ate_tolerance: float = tunable("rvio2_gtsam.diagnosis.effect_tests:ATE_TOLERANCE", "",
                                   "a recommended refit's ATE is not this factor above the base fit's ...")
    ate_alpha: float = tunable("rvio2_gtsam.diagnosis.effect_tests:ATE_ALPHA", "",
                               "... by more than chance: one-sided p of the paired ATE comparison")
    ate_blocks: int = tunable("rvio2_gtsam.diagnosis.effect_tests:ATE_BLOCKS", "blocks", "the ATE comparison's blocks of time")
    tail_quantile: float = tunable("rvio2_gtsam.diagnosis.effect_tests:TAIL_QUANTILE", "",
                                   "heavy tails: landmarks beyond this χ²(dof) quantile")
    chi2_band: tuple = tunable("rvio2_gtsam.diagnosis.effect_tests:CHI2_BAND", "",
                               "the consistency band of the ungated χ²/dof, before its sampling σ")
    diverged_ratio: float = tunable("rvio2_gtsam.diagnosis.effect_tests:DIVERGED_RATIO", "",
                                    "a refit whose χ²/dof exceeds the base's by this factor (plus sampling σ) diverged")
    gain_cap_quantile: float = tunable("rvio2_gtsam.diagnosis.effect_tests:GAIN_CAP_QUANTILE", "",
                                       "the predictive gain's robust cap of each innovation's d²")
    absorb_share: float = tunable("rvio2_gtsam.diagnosis.effect_tests:ABSORB_SHARE", "",
                                  "a finding an earlier head explains to this share is absorbed by it")
    comparable_fraction: float = tunable("rvio2_gtsam.diagnosis.effect_tests:COMPARABLE_FRACTION", "",
                                         "two refits' predictive gains are compared when they share this much")
    needed_share: float = tunable("rvio2_gtsam.diagnosis.effect_tests:NEEDED_SHARE", "",
                                  "nothing localized, χ²/dof in the band: a recommendation removes this share "
                                  "of the excess χ²/dof")
    sampling_sigmas: float = tunable("rvio2_gtsam.diagnosis.recording:SAMPLING_SIGMAS", "σ",
                                     "every χ²/dof comparison allows this many sampling σ, √(2/dof) each")
    early_stop_min_share: float = tunable("rvio2_gtsam.diagnosis.recording:EARLY_STOP_MIN_SHARE", "",
                                          "a refit is not stopped before this share of the data")
    early_stop_ratio: float = tunable("rvio2_gtsam.diagnosis.recording:EARLY_STOP_RATIO", "",
                                      "a refit running above this × the base's χ² is stopped (diverged)")
    location_bins: int = tunable("rvio2_gtsam.diagnosis.misfit_location:BINS", "bins", "bins along each coordinate")
    field_grid: tuple = tunable("rvio2_gtsam.diagnosis.misfit_location:FIELD_GRID", "cells",
                                "cells of the image field: columns, rows")
    location_min_observations: int = tunable("rvio2_gtsam.diagnosis.misfit_location:MIN_OBSERVATIONS", "observations",
                                             "a bin needs this many observations ...")
    location_min_landmarks: int = tunable("rvio2_gtsam.diagnosis.misfit_location:MIN_LANDMARKS", "landmarks",
                                          "... of this many landmarks to be tested")
    time_bin_s: float = tunable("rvio2_gtsam.diagnosis.misfit_location:TIME_BIN_S", "s",
                                "the shortest window of time tested")
    peak_windows_s: tuple = tunable("rvio2_gtsam.diagnosis.misfit_location:PEAK_WINDOWS_S", "s",
                                    "window widths of the excess-χ² peak")
    peak_permutations: int = tunable("rvio2_gtsam.diagnosis.misfit_location:PEAK_PERMUTATIONS", "permutations",
                                     "the excess peak's permutation test (seeded)")
    nearest_share: float = tunable("rvio2_gtsam.diagnosis.words:NEAREST_SHARE", "",
                                   "the headline names the nearest candidate of a location only when it removes this share")
    shape_knots: int = tunable("rvio2_gtsam.diagnosis.shape:KNOTS", "knots", "interior knots of the shape's cubic B-spline")
    shape_penalty: float = tunable("rvio2_gtsam.diagnosis.shape:PENALTY", "",
                                   "the shape's second-difference penalty, relative to the mean diagonal of XᵀX")
    shape_grid: int = tunable("rvio2_gtsam.diagnosis.shape:GRID", "points", "points at which the shape is reported")
    shape_min_observations: int = tunable("rvio2_gtsam.diagnosis.shape:MIN_OBSERVATIONS", "observations",
                                          "fewer: no shape")
    walk_density_factors: tuple = tunable("rvio2_gtsam.diagnosis.drift:DENSITY_FACTORS", "σ",
                                          "the drift test's walks: their spread over the run, in the constant fit's σ")
    max_speculated: int = tunable("rvio2_gtsam.diagnosis.drift:MAX_SPECULATED", "effects",
                                  "effects whose walks start before the verdict is known")
    outlier_px: float = tunable("rvio2_gtsam.diagnosis.residuals:OUTLIER_PX", "px",
                                "observations with a larger residual are left out of the figures' averages")
    min_bin: int = tunable("rvio2_gtsam.diagnosis.residuals:MIN_BIN", "observations",
                           "observations a bin of a binned camera curve needs to be drawn")
    where_lines: int = tunable("rvio2_gtsam.diagnosis.terminal:WHERE_LINES", "lines",
                               "locations of the misfit the terminal prints (diagnosis.json has all)")


def _frontend_default():
    from .frontend.tracker import TrackerParams

    return TrackerParams()


@dataclass(frozen=True)
class Options:
    """All the groups."""

    frontend: object = field(default_factory=_frontend_default)
    initialization: InitializationOptions = field(default_factory=InitializationOptions)
    motion_init: MotionInitOptions = field(default_factory=MotionInitOptions)
    fit_check: FitCheckOptions = field(default_factory=FitCheckOptions)
    noise: NoiseOptions = field(default_factory=NoiseOptions)
    filter: FilterOptions = field(default_factory=FilterOptions)
    smoother: SmootherOptions = field(default_factory=SmootherOptions)
    position: PositionOptions = field(default_factory=PositionOptions)
    diagnosis: DiagnosisOptions = field(default_factory=DiagnosisOptions)


DEFAULTS = Options()
_current = DEFAULTS


def current() -> Options:
    """The options in force in this process."""
    return _current


def bound_groups(options: Options):
    """``(group name, group)`` of the groups whose fields bind module constants."""
    return [(f.name, getattr(options, f.name)) for f in fields(options) if f.name != "frontend"]


def apply(options: Options) -> None:
    """Put ``options`` in force in this process: every bound module constant set to its field's value, in its
    module and in every loaded module of the package that imported it by name (``from m import NAME``: the
    same object under the same name)."""
    import sys

    global _current
    loaded = [m for n, m in list(sys.modules.items()) if n.startswith(("rvio2_gtsam", "factors")) and m is not None]
    for _, group in bound_groups(options):
        for f in fields(group):
            module_name, name = f.metadata["binds"].split(":")
            module = importlib.import_module(module_name)
            old, new = getattr(module, name), getattr(group, f.name)
            for m in loaded:
                if m is not module and getattr(m, name, None) is old:
                    setattr(m, name, new)
            setattr(module, name, new)
    _current = options


def as_dict(options: Options) -> dict:
    """``{group: {field: value}}`` (tuples as lists)."""
    def plain(v):
        return list(v) if isinstance(v, tuple) else v

    return {f.name: {g.name: plain(getattr(getattr(options, f.name), g.name)) for g in fields(getattr(options, f.name))}
            for f in fields(options)}


def differences(options: Options) -> dict:
    """The fields of ``options`` that differ from the defaults, ``{group: {field: value}}``."""
    mine, base = as_dict(options), as_dict(DEFAULTS)
    out = {g: {k: v for k, v in fs.items() if base[g][k] != v} for g, fs in mine.items()}
    return {g: fs for g, fs in out.items() if fs}


def record() -> dict:
    """What summary.json and diagnosis.json record of the options in force: ``{"changed": {group: {field:
    value}}}``, the fields that differ from the defaults (empty: the defaults)."""
    return {"changed": {} if current() is DEFAULTS else differences(current())}


def to_yaml(options: Options = DEFAULTS) -> str:
    """The options as one commented YAML file (``rvio2 config``)."""
    lines = ["# rvio2-gtsam options: every tunable, its unit and why (rvio2_gtsam/options.py).",
             "# Pass an edited copy with --config FILE.yaml to track, run, diagnose, crosscheck or demo; a key left out keeps",
             "# its default. This file as printed gives the same results as no file.", ""]
    values = as_dict(options)
    for f in fields(options):
        group = getattr(options, f.name)
        title = " ".join((type(group).__doc__ or "").split()).split(". ")[0].rstrip(".")
        lines.append(f"{f.name}:  # {title}")
        for g in fields(group):
            meta = g.metadata
            unit = f" [{meta['unit']}]" if meta.get("unit") else ""
            why = meta.get("why", "")
            comment = f"  # {why}{unit}" if why or unit else ""
            lines.append(f"  {g.name}: {_yaml_value(values[f.name][g.name])}{comment}")
        lines.append("")
    return "\n".join(lines)


def _yaml_value(value) -> str:
    """One value in YAML's flow style, as PyYAML reads it back (``1e-05`` would be a string: ``1.0e-05``)."""
    import yaml

    text = yaml.safe_dump(value, default_flow_style=True, width=10 ** 6).strip()
    return text[:-3].strip() if text.endswith("...") else text


def _line_of(text: str, group: str, key: str | None = None) -> int:
    """The 1-based line of ``group:`` (or of ``key:`` inside it) in a YAML text, 1 if not found."""
    in_group = False
    for i, line in enumerate(text.splitlines(), 1):
        stripped = line.split("#", 1)[0].rstrip()
        if not stripped:
            continue
        if not line.startswith((" ", "\t")):
            in_group = stripped.rstrip(":").strip() == group
            if in_group and key is None:
                return i
        elif in_group and key is not None and stripped.strip().split(":", 1)[0] == key:
            return i
    return 1


def _coerce(value, default, path: Path, line: int, where: str):
    if isinstance(default, bool) or default is None:
        if default is None or isinstance(value, bool) or value is None:
            return value
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(default, tuple):
        if isinstance(value, (list, tuple)) and len(value) == len(default):
            return tuple(_coerce(v, d, path, line, where) for v, d in zip(value, default))
        raise DataError(path, f"{where}: expected a list of {len(default)} values, got {value!r}", line=line)
    elif isinstance(default, str):
        if isinstance(value, str) or value is None:
            return value
    raise DataError(path, f"{where}: expected {type(default).__name__}, got {value!r}", line=line)


def from_yaml(path: str | Path) -> Options:
    """The defaults with the values of ``path`` (a file as ``rvio2 config`` prints, any subset of it).
    DataError ``FILE:LINE: problem`` on a key the options do not have, a value of the wrong type or count,
    or a file that is not YAML."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataError(path, "options file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(path, f"cannot read the options file: {e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        raise DataError(path, f"not YAML: {getattr(e, 'problem', e)}", line=None if mark is None else mark.line + 1) from None
    if data is None:
        return DEFAULTS
    if not isinstance(data, dict):
        raise DataError(path, "expected groups of options (frontend:, filter:, diagnosis:, ...)", line=1)
    groups = {f.name: getattr(DEFAULTS, f.name) for f in fields(DEFAULTS)}
    new = {}
    for gname, values in data.items():
        if gname not in groups:
            raise DataError(path, f"unknown group {gname!r} (known: {', '.join(groups)})", line=_line_of(text, str(gname)))
        if values is None:
            continue
        if not isinstance(values, dict):
            raise DataError(path, f"{gname}: expected its options, got {values!r}", line=_line_of(text, gname))
        group = groups[gname]
        known = {f.name: f for f in fields(group)}
        changes = {}
        for key, value in values.items():
            line = _line_of(text, gname, str(key))
            if key not in known:
                raise DataError(path, f"unknown option {gname}.{key} (known: {', '.join(known)})", line=line)
            if value is None and "None" in str(known[key].type):  # an option that null turns off
                changes[key] = None
                continue
            changes[key] = _coerce(value, getattr(group, key), path, line, f"{gname}.{key}")
        new[gname] = dataclasses.replace(group, **changes)
    return dataclasses.replace(DEFAULTS, **new)


# Module constants that are numbers and not options, and why (tests/test_options.py holds every other numeric
# module constant of rvio2_gtsam/ and factors/ to be an option's): by module prefix or "module:NAME".
NOT_OPTIONS: dict[str, str] = {
    "rvio2_gtsam.sim.": "the simulator's scene, trajectories and sensors: set by `rvio2 simulate`'s options and "
                        "SimConfig, not by the estimators' tunables",
    "rvio2_gtsam.sensors.altimeter.sim:": "the simulated altimeter (rate, noise): part of the simulator",
    "rvio2_gtsam.baseline.": "GTSAM's own VIO baselines, configured as their examples are (comparisons, not ours to tune)",
    "rvio2_gtsam.io.": "properties of the file formats and of the EuRoC hardware (ranges, resolution, rates)",
    "rvio2_gtsam.cli.run_cmd:FIT_FAILED_STATUS": "an exit code of the command line (docs/cli.md), not a tunable",
    "rvio2_gtsam.types:DEFAULT_POSITION_NOISE": "a data default: the Leica MS50's σ when leica0/sensor.yaml has none",
    "rvio2_gtsam.estimator.noise:MAD_TO_SIGMA": "a constant of the Gaussian (σ = 1.4826 MAD)",
    "rvio2_gtsam.evaluation.": "the evaluation's association of stamps (evo's max_diff), not the estimators'",
    "rvio2_gtsam.filter.driver:NO_CAMERA_WINDOW": "structural: the relative poses a term without a window needs",
    "rvio2_gtsam.filter.srf:TPQRT_BLOCK": "LAPACK's tpqrt block size: speed only, the same numbers",
    "rvio2_gtsam.smoother.marginals:_RELATIVE_RANK_TOL": "numerical rank tolerance of the marginals (round-off)",
    "factors.camera_model:": "power-series switch-over and length of the equidistant model (round-off)",
    "factors.so3:": "the small-angle switch-over of the SO(3) maps (round-off)",
    "factors.triangulation_kernel:": "the compiled kernel's result codes",
    "factors.position_term:FRAME_DIM": "structural: the dimension of the position frame [ψ, t]",
    "factors.gtsam_factors:REJECTED_RESIDUAL": "what a trial step that puts a landmark behind a camera costs the "
                                               "optimizer: a large constant, not a threshold",
}


def not_an_option(binds: str) -> str | None:
    """Why the module constant ``binds`` (``"module:NAME"``) is not an option, or None when it should be one."""
    for key, why in NOT_OPTIONS.items():
        if binds == key or (key.endswith((".", ":")) and binds.startswith(key)):
            return why
    return None
