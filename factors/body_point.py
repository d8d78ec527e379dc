"""Where a body point is at a sensor's time: the part-interval IMU integration shared by every term
that measures the trajectory directly (the position sensor, the altimeter, …), pure numpy.

A stamped measurement attaches to step ``k`` (the IMU at ``R_k``: origin, identity orientation, at
the step's IMU time ``t_k``); it was taken at ``t = t_k + τ``. The point ``ℓ`` (in ``I``) at ``t`` in
``G`` is ``z_G = R_G_Rk (p + R_{R_k I(t)} ℓ − p_Rk_G)`` with the relative pose from the **IMU term's
own discrete scheme** (factors.imu_term) over the part interval between ``t_k`` and ``t``:

- ``τ ≥ 0`` (forward, ``[t_k, t_k + τ]`` preintegrated in ``I_k``: ``ΔR, Δp, Δv``):
  ``R_{R_k I(t)} = ΔR``, ``p = v τ + ½ g τ² + Δp`` (in ``R_k``);
- ``τ < 0`` (backward, ``[t_k + τ, t_k]`` preintegrated in ``I(t)``, ``T = −τ``):
  ``R_{R_k I(t)} = ΔRᵀ``, ``v(t) = v − g T − ΔRᵀ Δv``, ``p = −v(t) T − ½ g T² − ΔRᵀ Δp``.

The deltas are re-integrated at the current biases and times on every evaluation (a few dozen
samples at most), so the result is an exact function of every variable and the Jacobians are the
exact derivatives of that discrete scheme: the biases through the preintegration's bias Jacobians,
the measurement's time through its interval-end-shift Jacobian (at ``τ`` → 0 this is the velocity
and angular rate at ``t``: ``∂z_G/∂τ = R_G_Rk (v + ω × ℓ)``), the step's time (``t_d``) through the
other end. The IMU white noise over the part interval is left out (≤ 0.1 mm over 0.15 s for the
ADIS16448). docs/adding_a_sensor.md shows how a term is written on it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import so3
from .calibration import Calibration
from .imu_term import ImuNoise, _integrate, _Steps

GLOBAL_STATE_KEYS: tuple[str, ...] = ("R_G", "p_G", "g", "v", "b_g", "b_a")  # the step's variables a term sees
_NO_NOISE = ImuNoise(0.0, 0.0, 0.0, 0.0)


class OutsideImu(ValueError):
    """The measurement's time ``t_k + τ`` is not covered by the IMU samples."""


@dataclass(frozen=True)
class StampedMeasurement:
    """One measurement attached to a step: ``z`` (its sensor's units), its stamp on the sensor's
    clock and the stamp of the step it attaches to (camera clock when the steps are images; then
    the step is at IMU time ``step_ns + t_d``)."""

    z: np.ndarray
    t_ns: int
    step_ns: int


def part_steps(t_ns: np.ndarray, ref_ns: int, s0: float, s1: float, moving: str) -> _Steps:
    """The IMU term's sub-intervals of ``[ref + s0, ref + s1]`` (seconds from ``ref_ns``, s0 ≤ s1)
    with the derivatives for a shift of one end only (``moving`` = ``"start"`` or ``"end"``);
    ``s0 == s1`` gives one sub-step of length 0 (the limit, for its Jacobian)."""
    tau = (np.asarray(t_ns, dtype=np.int64) - int(ref_ns)) * 1e-9
    if tau.size < 2 or tau[0] > s0 or tau[-1] < s1:
        raise OutsideImu(f"IMU samples do not cover [{s0:.6f}, {s1:.6f}] s around {int(ref_ns)} ns")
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


def part_delta(imu, ref_ns: int, s_step: float, s_meas: float, calib: Calibration, b_g, b_a, step_end: bool):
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


def point_in_G(meas: StampedMeasurement, imu, R_G_Rk, p_Rk_G, g_Rk, v_Ik, b_g, b_a, ell, t_offset: float,
               calib: Calibration, jacobians: bool = True, step_time: bool = False):
    """``(z_G, J)``: the body point ``ℓ`` (in ``I``) in ``G`` at the IMU time ``meas.t_ns + t_offset``
    (the sensor's clock offset, e.g. ``t_p``), the step being at IMU time ``meas.step_ns + t_d``.
    ``J`` (with ``jacobians``): ∂z_G by :data:`GLOBAL_STATE_KEYS` (3×3, rotations by right
    perturbation), ``"ell"`` (3×3), ``"t_meas"`` (3,: a shift of the measurement's time) and, with
    ``step_time``, ``"t_step"`` (3,: a shift of the step's time, i.e. ``t_d``).
    OutsideImu when the IMU samples do not reach the measurement's time."""
    R_G = np.asarray(R_G_Rk, dtype=float)
    p_G, g, v = (np.asarray(x, dtype=float).reshape(3) for x in (p_Rk_G, g_Rk, v_Ik))
    ell = np.asarray(ell, dtype=float).reshape(3)
    ref = int(meas.step_ns)
    s_step = float(calib.t_d)
    s_meas = (int(meas.t_ns) - ref) * 1e-9 + float(t_offset)
    tau = s_meas - s_step
    dR, dp, dv, Jbg, Jba, Jt, Js = part_delta(imu, ref, s_step, s_meas, calib, b_g, b_a, jacobians and step_time)
    if tau >= 0:
        R_ks = dR
        p = v * tau + 0.5 * g * tau * tau + dp
    else:
        T = -tau
        R_ks = dR.T
        p = -v * T + 0.5 * g * T * T + R_ks @ (dv * T - dp)
    q = p + R_ks @ ell - p_G
    zG = R_G @ q
    if not jacobians:
        return zG, {}
    # D = ∂q/∂(δθ, δp, δv) of the deltas; dq_dtau = ∂q/∂τ at fixed deltas
    if tau >= 0:
        D = np.hstack([-R_ks @ so3.skew(ell), np.eye(3), np.zeros((3, 3))])
        dq_dtau = v + g * tau
    else:
        D = np.hstack([so3.skew(R_ks @ (dv * T - dp + ell)), -R_ks, T * R_ks])
        dq_dtau = v - g * T - R_ks @ dv
    J = {"R_G": -R_G @ so3.skew(q), "p_G": -R_G, "g": R_G * (0.5 * tau * tau), "v": R_G * tau,
         "b_g": R_G @ D @ Jbg, "b_a": R_G @ D @ Jba, "ell": R_G @ R_ks, "t_meas": R_G @ (dq_dtau + D @ Jt)}
    if step_time:  # the step's time moves: τ = s_meas − t_d
        J["t_step"] = R_G @ (-dq_dtau + D @ Js)
    return zG, J
