"""The position-sensor term: a point rigidly mounted on the body at lever arm ``ℓ`` (in ``I``),
measured in the sensor's own world frame ``W`` at the IMU time ``t = t_stamp + t_p`` (e.g. the
EuRoC Leica MS50 tracking a prism), pure numpy. Conventions: docs/conventions.md (right
perturbations, additive otherwise); the guide that uses this term as its example is
docs/adding_a_sensor.md.

Measurement model::

    z = T_WG · (p_G_I(t) + R_GI(t) ℓ) + n,    n ~ N(0, σ_p² I₃)

``T_WG`` maps the estimator's global frame ``G`` into ``W``. Both are gravity aligned (``G`` by
the initialization, ``W`` because the sensor is levelled: checked on EuRoC, docs/adding_a_sensor.md),
so ``T_WG`` is a yaw and a translation: the 4-vector ``frame = [ψ, t_x, t_y, t_z]``,
``T_WG x = R_z(ψ) x + t`` (the estimator determines it; gravity fixes the other two angles).

In the robocentric state the measurement attaches to the **global state at step k**
(``R_G_Rk``, ``p_Rk_G``, ``g_Rk``: the pose of ``R_k`` in ``G``, gravity in ``R_k``) and the
newest velocity and biases (``v_Ik``, ``b_g``, ``b_a``): the IMU is at ``R_k`` (the origin,
identity orientation) at the step's IMU time ``t_k``, and the sensor's time ``t = t_k + τ`` with
``τ = (t_stamp − t_k,stamp) + t_p − t_d`` (``t_d`` only when the steps are camera images).
The pose at ``t`` comes from the **IMU term's own discrete scheme** (factors.imu_term: linear
interpolation of the samples, mean signal per sub-step, specific force rotated to the sub-step
middle) integrated over the part interval between ``t_k`` and ``t``:

- ``τ ≥ 0`` (forward, ``[t_k, t_k + τ]`` preintegrated in ``I_k``: ``ΔR, Δp, Δv``):
  ``R_{R_k I(t)} = ΔR``, ``p = v τ + ½ g τ² + Δp`` (in ``R_k``);
- ``τ < 0`` (backward, ``[t_k + τ, t_k]`` preintegrated in ``I(t)``, ``T = −τ``):
  ``R_{R_k I(t)} = ΔRᵀ``, ``v(t) = v − g T − ΔRᵀ Δv``, ``p = −v(t) T − ½ g T² − ΔRᵀ Δp``.

Then ``q = p + R_{R_k I(t)} ℓ − p_Rk_G`` and ``z_G = R_G_Rk q``. The deltas are re-integrated at
the current biases and ``τ`` on every evaluation (a few dozen samples at most), so the residual
is an exact function of every variable and the Jacobians below are the exact derivatives of
that discrete scheme: the biases through the preintegration's bias Jacobians, ``τ`` through its
interval-shift Jacobian (only the end at ``t`` moves; at ``τ`` → 0 this is the velocity and the
angular rate at ``t``: ``∂z_G/∂τ = R_G_Rk (v + ω × ℓ)``). The IMU white noise over the part
interval (≤ 0.1 mm over 0.15 s for the ADIS16448) is left out of the measurement covariance.
IMU intrinsics enter through the given calibration but are not variables of this term.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import so3
from .calibration import Calibration
from .imu_term import ImuNoise, _integrate, _Steps

POSITION_EFFECTS: tuple[str, ...] = ("position_lever_arm", "position_time_offset", "time_offset")
RESIDUAL_KEYS: tuple[str, ...] = ("R_G", "p_G", "g", "v", "b_g", "b_a", "frame")
FRAME_DIM = 4  # [ψ, t_x, t_y, t_z]
_NO_NOISE = ImuNoise(0.0, 0.0, 0.0, 0.0)
_EZ = np.array([0.0, 0.0, 1.0])


class PositionOutsideImu(ValueError):
    """The measurement's time ``t_k + τ`` is not covered by the IMU samples."""


@dataclass(frozen=True)
class PositionMeasurement:
    """One position measurement attached to a step: ``z`` (3,) in ``W`` [m], its stamp on the
    position sensor's clock and the stamp of the step it attaches to (camera clock when the steps
    are images; then the step is at IMU time ``step_ns + t_d``)."""

    z: np.ndarray
    t_ns: int
    step_ns: int


def rot_z(psi: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def time_between(meas: PositionMeasurement, calib: Calibration) -> float:
    """``τ = t − t_k`` [s]: the measurement's IMU time minus the step's."""
    return (int(meas.t_ns) - int(meas.step_ns)) * 1e-9 + float(calib.t_p) - float(calib.t_d)


def whiten(r, J: dict, sigma: float):
    """``r/σ``, ``J/σ``: the square-root cost term of an isotropic measurement noise σ [m]."""
    return np.asarray(r) / sigma, {k: np.asarray(v) / sigma for k, v in J.items()}


def part_steps(t_ns: np.ndarray, ref_ns: int, s0: float, s1: float, moving: str) -> _Steps:
    """The IMU term's sub-intervals of ``[ref + s0, ref + s1]`` (seconds from ``ref_ns``, s0 ≤ s1)
    with the derivatives for a shift of one end only (``moving`` = ``"start"`` or ``"end"``);
    ``s0 == s1`` gives one sub-step of length 0 (the limit, for its Jacobian)."""
    tau = (np.asarray(t_ns, dtype=np.int64) - int(ref_ns)) * 1e-9
    if tau.size < 2 or tau[0] > s0 or tau[-1] < s1:
        raise PositionOutsideImu(f"IMU samples do not cover [{s0:.6f}, {s1:.6f}] s around {int(ref_ns)} ns")
    lo = int(np.searchsorted(tau, s0, side="right"))
    hi = int(np.searchsorted(tau, s1, side="left"))
    cuts = np.unique(np.concatenate([[s0], tau[lo:hi], [s1]]))
    if cuts.size == 1:
        cuts = np.array([s0, s0])
    start, end = cuts[:-1], cuts[1:]
    a = np.minimum(np.searchsorted(tau, start, side="right") - 1, tau.size - 2)
    width = tau[a + 1] - tau[a]
    mu = 0.5 * ((start - tau[a]) + (end - tau[a])) / width
    N = start.size
    dh, dmu = np.zeros(N), np.zeros(N)
    if moving == "start":
        dh[0], dmu[0] = -1.0, 0.5 / width[0]
    else:
        dh[-1], dmu[-1] = 1.0, 0.5 / width[-1]
    return _Steps(a=a, mu=mu, h=end - start, dh=dh, dmu=dmu)


def _part_delta(imu, ref_ns: int, s_step: float, s_meas: float, calib: Calibration, b_g, b_a, step_end: bool):
    """``(ΔR, Δp, Δv)`` over the part interval between the step (``ref + s_step``) and the
    measurement (``ref + s_meas``), seconds from ``ref_ns``, and their Jacobians (9×3, 9×3) w.r.t.
    b_g, b_a and (9,) w.r.t. a shift of the measurement end; with ``step_end`` also (9,) w.r.t. a
    shift of the step end (None otherwise)."""
    t_ns, gyro, accel = imu
    forward = s_meas >= s_step
    s0, s1 = (s_step, s_meas) if forward else (s_meas, s_step)
    lo = max(int(np.searchsorted(t_ns, ref_ns + int(np.floor(s0 * 1e9)), side="right")) - 2, 0)
    hi = min(int(np.searchsorted(t_ns, ref_ns + int(np.ceil(s1 * 1e9)), side="left")) + 2, len(t_ns))
    t_ns, g, a = t_ns[lo:hi], gyro[lo:hi], accel[lo:hi]
    out = []
    for moving in (("end", "start") if forward else ("start", "end"))[: 2 if step_end else 1]:
        steps = part_steps(t_ns, ref_ns, s0, s1, moving)
        with np.errstate(invalid="ignore", divide="ignore"):  # a zero-length sub-step: 0/0 in the (unused) noise
            out.append(_integrate(steps.mean(g), steps.mean(a), steps.h, steps.dh, steps.mean_rate(g),
                                  steps.mean_rate(a), s1 - s0, calib, calib, b_g, b_a, _NO_NOISE, ("time_offset",)))
    pre = out[0]
    return (pre.dR, pre.dp, pre.dv, pre.jacobians["b_g"], pre.jacobians["b_a"], pre.jacobians["time_offset"][:, 0],
            out[1].jacobians["time_offset"][:, 0] if step_end else None)


def position_residual(meas: PositionMeasurement, imu, R_G_Rk, p_Rk_G, g_Rk, v_Ik, b_g, b_a, frame,
                      calib: Calibration, effects=(), jacobians: bool = True):
    """Residual ``ẑ − z`` (3, metres, unwhitened) of one position measurement and its Jacobians.

    ``imu`` = (t_ns, gyro, accel) samples (IMU clock); the step is at IMU time ``meas.step_ns + t_d``;
    ``frame`` = [ψ, t] of ``T_WG``; ``calib`` carries ``ℓ = p_I_P``, ``t_p``, ``t_d`` and the IMU
    intrinsics. Jacobians by variable name (:data:`RESIDUAL_KEYS`, rotations by right perturbation)
    and by effect name (of ``effects``, a subset of :data:`POSITION_EFFECTS`).
    PositionOutsideImu when the IMU samples do not reach the measurement's time."""
    effects = tuple(effects)
    for name in effects:
        if name not in POSITION_EFFECTS:
            raise ValueError(f"effect {name!r} does not enter the position term (it takes: {', '.join(POSITION_EFFECTS)})")
    R_G = np.asarray(R_G_Rk, dtype=float)
    p_G, g, v = (np.asarray(x, dtype=float).reshape(3) for x in (p_Rk_G, g_Rk, v_Ik))
    frame = np.asarray(frame, dtype=float).reshape(FRAME_DIM)
    ell = np.asarray(calib.p_I_P, dtype=float).reshape(3)
    ref = int(meas.step_ns)
    s_step = float(calib.t_d)
    s_meas = (int(meas.t_ns) - ref) * 1e-9 + float(calib.t_p)
    tau = s_meas - s_step
    dR, dp, dv, Jbg, Jba, Jt, Js = _part_delta(imu, ref, s_step, s_meas, calib, b_g, b_a,
                                               jacobians and "time_offset" in effects)
    if tau >= 0:
        R_ks = dR
        p = v * tau + 0.5 * g * tau * tau + dp
    else:
        T = -tau
        R_ks = dR.T
        p = -v * T + 0.5 * g * T * T + R_ks @ (dv * T - dp)
    q = p + R_ks @ ell - p_G
    zG = R_G @ q
    Rz = rot_z(frame[0])
    r = Rz @ zG + frame[1:] - np.asarray(meas.z, dtype=float).reshape(3)
    if not jacobians:
        return r, {}
    A = Rz @ R_G  # ∂z_W/∂q
    # D = ∂q/∂(δθ, δp, δv) of the deltas; dq_dtau = ∂q/∂τ at fixed deltas
    if tau >= 0:
        D = np.hstack([-R_ks @ so3.skew(ell), np.eye(3), np.zeros((3, 3))])
        dq_dtau = v + g * tau
    else:
        D = np.hstack([so3.skew(R_ks @ (dv * T - dp + ell)), -R_ks, T * R_ks])
        dq_dtau = v - g * T - R_ks @ dv
    J = {
        "R_G": -A @ so3.skew(q),
        "p_G": -A,
        "g": A * (0.5 * tau * tau),
        "v": A * tau,
        "b_g": A @ D @ Jbg,
        "b_a": A @ D @ Jba,
        "frame": np.column_stack([np.cross(_EZ, Rz @ zG), np.eye(3)]),
    }
    for name in effects:
        if name == "position_lever_arm":
            J[name] = A @ R_ks
        elif name == "position_time_offset":  # moves the measurement end
            J[name] = (A @ (dq_dtau + D @ Jt))[:, None]
        else:  # time_offset moves the step end (the state's time), τ = s_meas − t_d
            J[name] = (A @ (-dq_dtau + D @ Js))[:, None]
    return r, J
