"""Plain-words explanation of every effect of CONVENTIONS §5: what it is, and the residual
signature by which a model that lacks it fails (what to look for in the figures)."""
from __future__ import annotations

from factors.effects import EFFECT_NAMES, EFFECTS

from ..sensors import SENSORS

SIGNATURES: dict[str, str] = {
    "time_offset": (
        "The camera and the IMU clocks are offset: each image was taken t_d later (or earlier) than "
        "its stamp says, so the model puts the camera at the wrong pose along the motion. Signature: "
        "camera residuals along the direction of the image motion, growing linearly with the image "
        "speed (the same at every image row), largest during fast rotations; an apparent time offset "
        "that is constant over the image (residual_vs_speed.png, residual_vs_row.png)."),
    "rolling_shutter": (
        "The image rows are exposed one after the other during the readout time t_r, the model "
        "assumes they are all exposed at once. Signature: camera residuals along the image motion, "
        "growing with the image speed *and* with the image row (zero at the top row, largest at the "
        "bottom): an apparent time offset that grows linearly from top to bottom (residual_vs_row.png)."),
    "extrinsic_rotation": (
        "The camera is rotated with respect to the IMU by a small angle the model does not know, so "
        "the rotation the gyroscope measures and the rotation the images show disagree. Signature: "
        "camera residuals that grow with the angular rate, a rotation-like field over the whole image "
        "whose direction follows the rotation axis (residual_field.png); gravity and the accelerometer "
        "disagree with the camera's vertical."),
    "extrinsic_translation": (
        "The lever arm between the IMU and the camera is off: rotations of the IMU move the camera by "
        "ω × δp, which the model ignores. Signature: camera residuals that grow with the angular rate "
        "and are larger for near landmarks (a translation-like parallax field), small in pure "
        "translation; one-axis rotation leaves the lever arm along the axis unobservable."),
    "focal_length": (
        "The focal length is wrong: the image is scaled about the principal point. Signature: radial "
        "camera residuals growing linearly with the distance from the principal point (same sign at "
        "every radius; residual_vs_radius.png), which also mis-scales the rotation seen by the camera "
        "relative to the gyroscope."),
    "principal_point": (
        "The optical centre is off: the whole image is shifted, which looks like a small camera "
        "rotation that changes with the viewing direction. Signature: a nearly uniform residual field "
        "(the same arrow over the image, residual_field.png) that depends on the rotation of the "
        "camera, plus a radial distortion pattern centred on the wrong point."),
    "radial_distortion": (
        "The lens distortion k1, k2 is wrong. Signature: radial camera residuals near zero at the centre "
        "and growing with the third and higher powers of the radius, largest at the borders and corners "
        "(residual_vs_radius.png), changing sign with radius if k1 and k2 err in opposite directions."),
    "tangential_distortion": (
        "The decentring distortion p1, p2 is wrong (the lens is tilted relative to the sensor). "
        "Signature: residuals growing with the square of the radius that are not radially symmetric: "
        "tangential and radial parts that change direction around the image (residual_field.png)."),
    "gyro_intrinsics": (
        "The gyroscope's scale factors or axis misalignment are off: the measured rotation is scaled or "
        "leaks between axes. Signature: IMU rotation residuals (and camera residuals during rotation) "
        "growing linearly with the angular rate about the affected axis (imu_residuals.png); needs "
        "rotation about every axis to be observed (the self-calibration paper, Table 2)."),
    "accel_intrinsics": (
        "The accelerometer's scale factors or axis misalignment are off: the measured specific force "
        "(gravity included) is scaled or leaks between axes. Signature: IMU velocity and position "
        "residuals growing with the specific force along the affected axis (imu_residuals.png), a "
        "trajectory scale or tilt error; needs varying acceleration on every axis (Table 2)."),
    "gyro_g_sensitivity": (
        "The gyroscope responds to acceleration (g-sensitivity T_g): a gyro bias that changes with the "
        "specific force and so with the orientation to gravity. Signature: IMU rotation residuals growing "
        "with the specific force per axis (imu_residuals.png), a drift in attitude that depends on how "
        "the sensor is held; needs varying acceleration on every axis (Table 2)."),
}
# the plugin sensors' effects: each plugin explains its own (rvio2_gtsam/sensors/<name>/__init__.py);
# so does an effect written as a plugin (factors/effect_plugins/, its Effect's ``signature``)
for _sensor in SENSORS.values():
    SIGNATURES.update(_sensor.explanations)
SIGNATURES.update({name: e.signature for name, e in EFFECTS.items() if e.signature})
assert set(SIGNATURES) == set(EFFECT_NAMES), sorted(set(SIGNATURES) ^ set(EFFECT_NAMES))  # every effect explained


def explanation(name: str, observable: bool = True, finding: bool = False, p_value: float | None = None,
                absorbed_by: str | None = None) -> str:
    """One paragraph for the diagnosis: the signature, plus what the test says about this data set
    (``absorbed_by``: the finding whose refit explains the same misfit better, effect_tests.group_findings)."""
    text = SIGNATURES[name]
    if not observable:
        return text + (" On this data set the motion does not inform every parameter of this effect (posterior σ "
                       "not below half its prior σ on every component), so it is not a finding whatever its p-value.")
    if finding and absorbed_by:
        return text + (f" Its estimate differs significantly from the nominal value, but it absorbs the same misfit as "
                       f"{absorbed_by}: {absorbed_by}'s refit removes what this one explains of the model's residual, and "
                       f"explains the data better. Add {absorbed_by} and diagnose again to see whether anything of "
                       f"{name} remains.")
    if finding:
        return text + " Its estimate differs significantly from the nominal value (a finding)."
    return text
