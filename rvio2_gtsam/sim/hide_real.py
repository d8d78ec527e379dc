"""Hide a known physical effect (CONVENTIONS §5) in *real* measurements, exactly, so that the
diagnosis can be tested on real data with a known answer (``rvio2 hide``).

"Hide effect NAME with value v" returns a data set whose measurements are what the sensors would
have produced had their true calibration differed from the data's (unknown) true calibration by
``v``; the declared calibration (``cam0/sensor.yaml``, ``imu0/sensor.yaml``) is left unchanged. The
estimate of the effect fitted on the new data should then move from its estimate on the original
data by ``v`` (the absolute camera parameters: to ``v`` itself, see "Exactness" below).
Every formula is the physics layer's (factors.camera_model, factors.effects, factors.imu_model);
nothing here re-derives one. Per effect:

- ``time_offset`` (t_d, s): §2 says image k, stamped ``t_k``, was taken at IMU time
  ``t_k + t_d``. For the same exposures to satisfy ``t_imu = t'_k + (t_d + v)``, every camera stamp
  (``cam0/data.csv``, ``tracks.csv``) moves by **−v**: ``t'_k = t_k − round(v·1e9)`` ns, in int64
  arithmetic (the value applied is the rounded one, reported in ``info["effects"]``). Images whose
  IMU time leaves the IMU samples ``[t_imu,0, t_imu,N]`` under the declared ``t_d`` or under
  ``t_d + v`` are dropped with their observations (``dropped["images_outside_imu"]``,
  ``dropped["observations_outside_imu"]``). Image file names are kept (they name the files).
  ``v`` is a change: the effect's parameter is the absolute ``t_d`` (its nominal the declared
  ``timeshift_cam_imu``), so the hidden calibration holds ``t_d = declared + v``.
- ``extrinsic_rotation`` (δθ, rad): ``R_IC' = R_IC·Exp(δθ)`` (effects.get_effect(...).applied), the
  camera centre unchanged, so a bearing ``b_C`` becomes ``b_C' = R_IC'ᵀ R_IC b_C``: each pixel is
  undistorted with the declared camera, its bearing rotated, and projected with the declared camera.
- ``focal_length``, ``principal_point``, ``radial_distortion``, ``tangential_distortion``:
  undistort with the declared camera, project with ``get_effect(name).applied(nominal, nominal, v)``.
- ``gyro_intrinsics``, ``accel_intrinsics`` (D_w, D_a) and ``gyro_g_sensitivity`` (T_g): the original
  samples are taken as the *true* signals of a sensor whose intrinsics hold only the hidden effect
  (``calib_h``: nominal plus ``v``), and passed through that sensor's forward model,
  ``(ω_m', a_m') = factors.imu_model.imu_measurement(calib_h, ω_m, a_m)``, i.e.
  ``ω_m' = D_w,h⁻¹ ω_m + T_g,h a_m``, ``a_m' = D_a,h⁻¹ a_m``: **the inverse D⁻¹ is applied to the
  samples** (and ``imu_correction(calib_h, ω_m', a_m')`` gives the original samples back exactly).

The camera effects are applied together (one undistortion with the declared camera, the rotation,
one projection with the camera holding every hidden intrinsic), so any combination is exact.
Observations that cannot be mapped are dropped and counted: ``undistort_failed`` (the declared
camera has no preimage of the pixel), ``behind_camera`` (the rotated bearing has z ≤ 0),
``outside_valid_region`` (past the fold of the new distortion, where it is not one-to-one).
Pixels are not clipped to the image: real tracks may already leave it (``rvio2 import eqvio``'s
undistorted pixels do).

Exactness (what moves by exactly ``v`` when the data's true calibration is not the declared one):

- ``time_offset``: exact, ``t_d,new = t_d,true + v`` (to the 1 ns rounding).
- ``extrinsic_rotation``: the rotation is exact, ``R_IC,new = R_IC,true·Exp(δθ)``, when the declared
  intrinsics are the true ones (the pixel ↔ bearing map is the declared camera's); the estimated
  ``δθ`` then moves by ``v`` to first order (``Log(Exp(a)Exp(v)) ≈ a + v``).
- camera intrinsics: the new pixels are ``project_C' ∘ undistort_C,declared ∘ project_C,true``,
  exactly the camera ``C'`` when the declared camera is the true one; otherwise (pinhole, first
  order) the estimate moves by ``v − nominal`` from its estimate on the original data.
- ``gyro_intrinsics``: with ``ω = D_w (ω_m − b_g − T_g a)`` (imu_model.imu_correction) the new data
  satisfy it exactly with ``D_w,new = D_w,true·D_w,h``, ``b_g,new = D_w,h⁻¹ b_g``,
  ``T_g,new = D_w,h⁻¹ T_g`` (and noise ``D_w,h⁻¹ n_g``, a ~1 % change of its density). So the fitted
  ``D_w`` moves to ``D̂_w·D_h`` (right product: equal to ``D_h·D̂_w`` to first order, and exactly when
  ``D̂_w = I``), and the **gyro bias estimate changes to ``D_h⁻¹ b̂_g``**.
- ``accel_intrinsics``: likewise ``a = R_aIᵀ D_a (a_m − b_a)`` holds exactly with
  ``D_a,new = D_a,true·D_a,h`` and ``b_a,new = D_a,h⁻¹ b_a`` (the accelerometer bias estimate changes).
- ``gyro_g_sensitivity``: ``ω_m' = ω_m + T_h a_m`` uses the *measured* specific force
  ``a_m = T_a a + b_a + n_a``, so ``T_g,new = T_g,true + T_h T_a`` (``≈ T_g + T_h``; ``T_a ≈ I``) and
  the rest, ``T_h (b_a + n_a)``, is a constant gyro bias change ``T_h b_a`` plus a negligible noise.
- Ground truth (IMU clock, pose) is unchanged; its bias columns, when present, get the same linear
  map as the samples (``imu_measurement(calib_h, b_w, b_a)``: ``b_g' = D_w,h⁻¹ b_g + T_h b_a``,
  ``b_a' = D_a,h⁻¹ b_a``), so they stay the true biases of the new data.

Not hidable exactly in real measurements (ValueError naming the reason): ``rolling_shutter`` and
``extrinsic_translation`` (both move a pixel by an amount that depends on the landmark's depth and
the motion during readout, which real tracks do not carry), and the position effects.
"""
from __future__ import annotations

from ..errors import UsageError

from dataclasses import replace

import numpy as np

from factors.calibration import Calibration
from factors.camera_model import in_valid_region, project, undistort
from factors.effects import EFFECTS, effects_where, get_effect
from factors.imu_model import imu_measurement

from ..calibration import calibration_from_sensors
from ..types import Dataset, GroundTruth, ImageStamps, ImuSamples, Tracks

# how each effect is hidden, from the registry (factors/effects.py Effect.hidden_in_real / not_hidable)
TIME_EFFECTS = effects_where(hidden_in_real="stamps")  # a shift of the camera stamps
CAMERA_EFFECTS = effects_where(hidden_in_real="pixels")  # one map of every tracked pixel
IMU_EFFECTS = effects_where(hidden_in_real="imu")  # the IMU forward model on the measured samples
HIDABLE_IN_REAL: tuple[str, ...] = TIME_EFFECTS + CAMERA_EFFECTS + IMU_EFFECTS
NOT_HIDABLE = {n: e.not_hidable for n, e in EFFECTS.items() if not e.hidden_in_real}


DROP_REASONS = ("images_outside_imu", "observations_outside_imu", "undistort_failed", "behind_camera",
                "outside_valid_region")


def _check_hidable(name: str) -> None:
    get_effect(name)  # UnknownEffect (a ValueError) naming the known effects
    if name in NOT_HIDABLE:
        raise UsageError(f"effect {name} cannot be hidden exactly in real measurements: {NOT_HIDABLE[name]} "
                         f"(hidable: {', '.join(HIDABLE_IN_REAL)})")


def declared_calibration(dataset: Dataset) -> Calibration:
    """The calibration the data set declares (its sensor.yaml files; IMU intrinsics nominal)."""
    if dataset.camera_sensor is None:
        return Calibration()
    return calibration_from_sensors(dataset.camera_sensor, dataset.imu_sensor)


def hide_effect(dataset: Dataset, name: str, value) -> tuple[Dataset, dict]:
    """``dataset`` with effect ``name`` hidden at ``value`` (module docstring), and an info dict
    ``{"effects": {name: value applied}, "dropped": {reason: count}, "notes": [...]}``."""
    return hide_effects(dataset, {name: value})


def hide_effects(dataset: Dataset, effects: dict) -> tuple[Dataset, dict]:
    """Several effects at once (each at most once): camera effects in one pixel map, IMU effects in
    one forward model, the time offset as a stamp shift. See :func:`hide_effect`."""
    values = {}
    for name, value in effects.items():
        _check_hidable(name)
        values[name] = np.asarray(value, dtype=float).reshape(-1)
    nominal = declared_calibration(dataset)
    camera_names = [n for n in values if n in CAMERA_EFFECTS or n in TIME_EFFECTS]
    if camera_names and (dataset.camera_sensor is None or dataset.images is None):
        raise UsageError(f"{dataset.root}: effect {camera_names[0]} needs a camera (cam0), the data set has none")
    # every effect's calibration through the effect layer (validates sizes, finiteness, distortion model)
    # (time_offset's parameter is the absolute t_d, nominal the declared one: hiding v makes it t_d + v)
    hidden = nominal.copy()
    for name, v in values.items():
        hidden = get_effect(name).applied(hidden, nominal, nominal.t_d + v if name == "time_offset" else v)
    dropped = {k: 0 for k in DROP_REASONS}
    applied: dict[str, list[float]] = {}
    notes: list[str] = []
    out = replace(dataset)

    if any(n in CAMERA_EFFECTS for n in values) and dataset.tracks is not None:
        out.tracks, counts = _hide_in_pixels(dataset.tracks, nominal, hidden)
        for k, c in counts.items():
            dropped[k] += c
    for n in values:
        if n in CAMERA_EFFECTS:
            applied[n] = get_effect(n).value(hidden, nominal).tolist()
    if "time_offset" in values:
        shift_ns = int(round((hidden.t_d - nominal.t_d) * 1e9))
        out.images, out.tracks, n_img, n_obs = _shift_camera_stamps(out.images, out.tracks, dataset.imu.t_ns,
                                                                    nominal.t_d, shift_ns)
        dropped["images_outside_imu"] += n_img
        dropped["observations_outside_imu"] += n_obs
        applied["time_offset"] = [shift_ns / 1e9]
        if n_img:
            notes.append(f"time_offset: {n_img} image(s) and their {n_obs} observation(s) dropped: their IMU time "
                         f"under t_d or t_d + v lies outside the IMU samples")
    imu_names = [n for n in values if n in IMU_EFFECTS]
    if imu_names:
        imu_h = Calibration()  # nominal IMU intrinsics holding only the hidden IMU effects
        for n in imu_names:
            imu_h = get_effect(n).applied(imu_h, Calibration(), values[n])
            applied[n] = values[n].tolist()
        gyro, accel = imu_measurement(imu_h, dataset.imu.gyro, dataset.imu.accel)
        out.imu = ImuSamples(dataset.imu.t_ns.copy(), gyro, accel)
        if dataset.groundtruth is not None and (dataset.groundtruth.b_w is not None or dataset.groundtruth.b_a is not None):
            out.groundtruth = _hide_in_biases(dataset.groundtruth, imu_h)
            notes.append("ground-truth biases mapped like the samples (b_g' = D_w,h⁻¹ b_g + T_g,h b_a, "
                         "b_a' = D_a,h⁻¹ b_a)")
        notes.append("IMU: samples mapped by the forward model of the hidden intrinsics (D⁻¹ applied); the bias "
                     "estimates change accordingly (b_g → D_w,h⁻¹ b_g + T_g,h b_a, b_a → D_a,h⁻¹ b_a)")
    return out, {"effects": {n: applied[n] for n in values}, "dropped": dropped, "notes": notes}


def _hide_in_pixels(tracks: Tracks, nominal: Calibration, hidden: Calibration) -> tuple[Tracks, dict]:
    """Undistort with the declared camera, rotate the bearing into the hidden camera frame, project
    with the hidden camera; drop (and count) the observations that cannot be mapped."""
    x_n = undistort(nominal.camera, tracks.uv)
    ok_undist = np.all(np.isfinite(x_n), axis=1)
    b = np.column_stack([np.where(ok_undist[:, None], x_n, 0.0), np.ones(len(x_n))])
    R = hidden.R_IC.T @ nominal.R_IC  # b_C' = R_IC'^T R_IC b_C (the camera centre is unchanged)
    b_new = b @ R.T
    in_front = b_new[:, 2] > 0.0
    valid = in_valid_region(hidden.camera, b_new, min_depth=0.0)
    keep = ok_undist & in_front & valid
    uv = project(hidden.camera, b_new[keep])
    counts = {"undistort_failed": int(np.sum(~ok_undist)),
              "behind_camera": int(np.sum(ok_undist & ~in_front)),
              "outside_valid_region": int(np.sum(ok_undist & in_front & ~valid))}
    return Tracks(tracks.t_ns[keep].copy(), tracks.feature_id[keep].copy(), uv), counts


def _shift_camera_stamps(images: ImageStamps, tracks: Tracks | None, imu_t_ns: np.ndarray, t_d: float,
                         shift_ns: int):
    """Camera stamps ``t − shift_ns`` (§2: ``t_imu = t_cam + t_d``, t_d larger by the shift); images
    whose IMU time under ``t_d`` or ``t_d + shift`` leaves the IMU samples are dropped."""
    t_new = images.t_ns.astype(np.int64) - np.int64(shift_ns)
    td_ns = np.int64(int(round(t_d * 1e9)))
    lo, hi = np.int64(imu_t_ns[0]), np.int64(imu_t_ns[-1])
    keep = np.ones(len(t_new), dtype=bool)
    for t_imu in (t_new + td_ns, t_new + td_ns + np.int64(shift_ns)):
        keep &= (t_imu >= lo) & (t_imu <= hi)
    names = [n for n, k in zip(images.filenames, keep) if k] if images.filenames else []
    new_images = ImageStamps(t_new[keep], names)
    if tracks is None:
        return new_images, None, int(np.sum(~keep)), 0
    kept_old = images.t_ns[keep]
    obs = np.isin(tracks.t_ns, kept_old)
    new_tracks = Tracks(tracks.t_ns[obs].astype(np.int64) - np.int64(shift_ns), tracks.feature_id[obs].copy(),
                        tracks.uv[obs].copy())
    return new_images, new_tracks, int(np.sum(~keep)), int(np.sum(~obs))


def _hide_in_biases(gt: GroundTruth, imu_h: Calibration) -> GroundTruth:
    n = len(gt.t_ns)
    b_w = np.zeros((n, 3)) if gt.b_w is None else np.asarray(gt.b_w, float)
    b_a = np.zeros((n, 3)) if gt.b_a is None else np.asarray(gt.b_a, float)
    b_w2, b_a2 = imu_measurement(imu_h, b_w, b_a)  # the same linear map as the samples
    return replace(gt, b_w=None if gt.b_w is None else b_w2, b_a=None if gt.b_a is None else b_a2)
