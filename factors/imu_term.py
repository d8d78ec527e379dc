"""The robocentric IMU term (R-VIO eq. 5–15, R-VIO2 §III-B eq. 11–21), numpy (the recursion over
sub-steps also compiled: factors/imu_kernel.py).

Conventions (docs/conventions.md): right perturbations ``R = R̂ Exp(δθ)``, additive otherwise.

Preintegration in ``R_k`` (= ``I`` at IMU time ``t_k + t_d``) over ``[t_k + t_d, t_{k+1} + t_d]``.
The samples are instantaneous values of the signal at their stamps, so the raw signal
``(ω_m, a_m)`` is their linear interpolation in time (a zero-order hold would lag it by half a
sample). The interval is cut at every sample stamp inside it; on each sub-interval ``[s, e]`` of
length ``h`` the step takes the MEAN of the interpolated raw signal at ``s`` and at ``e``
(the mean of two consecutive samples inside; at the interval ends the boundary value is
interpolated between the two samples around the end), corrects it with CONVENTIONS §3
(self-calibration paper eqs. 14–15; the correction is affine, so this equals correcting first)
``a = R_aIᵀ D_a (a_m − b_a)``, ``ω = D_w (ω_m − b_g − T_g a)``, rotates the specific force to the
sub-step's middle, ``a_eff = Exp(ω h/2) a`` (still in the sub-step's start frame), and takes the
Euler step ``Δp ← Δp + Δv h + ½ ΔR a_eff h²``, ``Δv ← Δv + ΔR a_eff h``, ``ΔR ← ΔR Exp(ω h)``.
That is exactly GTSAM's ``ManifoldPreintegration`` (``NavState::update``) fed the sequence
(a_eff, ω, h); GTSAM would however take a_eff as a fixed measurement, while here it depends on
ω (the bias, intrinsics and noise Jacobians below carry that).
Coverage needs a sample at or before the start and one at or after the end. At duplicate
stamps the signal jumps: a sub-interval uses the later sample at its start and the earlier at its end.

The Jacobians of ``(δθ, δp, δv)`` w.r.t. every parameter block (biases, IMU intrinsics and the
time offset ``t_d``) are the exact derivatives of this discrete scheme, propagated alongside it;
a_eff contributes ``∂a_eff/∂a = Exp(ω h/2)`` and ``∂a_eff/∂ω = −½h Exp(ω h/2) ⌊a×⌋ J_r(ω h/2)``.
``t_d`` moves both interval ends: the first and last sub-interval lengths change
(``∂h_first/∂t_d = −1``, ``∂h_last/∂t_d = +1``, 0 when one sub-interval spans the interval;
h enters Exp(ω h) and Exp(ω h/2), ``∂a_eff/∂h = ½ ω × a_eff``) and
so do the interpolated boundary values, hence the first and last mean signals
(``∂mean/∂t_d = ½ (x_b − x_a)/(τ_b − τ_a)`` on the segment ``[τ_a, τ_b]`` holding the end, twice
that when one sub-interval spans the interval). The derivative is that of the smooth branch:
an end exactly on a sample stamp is a kink of the interpolated signal.

Noise: white noise of density σ enters each sub-step's mean signal as independent noise of
variance ``σ²/h`` (the discretization GTSAM uses), bias random walk ``σ_w² h`` per sub-step,
propagated to first order through the same exact step Jacobians (the gyro noise also reaches
δp, δv through a_eff, which GTSAM fed a_eff does not model). Averaging two samples makes
consecutive sub-steps share a sample, which this ignores: with independent σ/√Δt noise on the
samples the residual is smaller than modelled (conservative: on the simulator the expected χ²
per 3-row group is θ 2.85, p 2.77, v 2.63 instead of 3; tests/test_imu_term.py).

Accuracy (noise-free): ΔR, Δp and Δv are all second order in the sample period. Without the
rotation to the sub-step middle (the mean, ≈ mid-sub-step, force rotated with ΔR at the
sub-step START) Δp, Δv were first order, missing ``½ h² ΔR ⌊ω×⌋ a`` per step.
The residual (docs/conventions.md, "IMU term") corrects the preintegration to first order in
every block, as GTSAM does for the biases (Forster et al.), and is whitened by the caller with
:func:`whiten` (R-VIO2 eq. 20–21).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from . import imu_kernel, so3
from .calibration import Calibration
from .imu_model import imu_terms
from .effects import entering, get_effect, upper_triangular_from_vector

IMU_EFFECTS: tuple[str, ...] = entering("imu")  # the registry's (factors/effects.py)
BIAS_BLOCKS: tuple[str, ...] = ("b_g", "b_a")
RESIDUAL_KEYS: tuple[str, ...] = ("g", "v0", "b_g0", "b_a0", "R_rel", "p_rel", "v1", "b_g1", "b_a1")

_I3 = np.eye(3)
# unit perturbations of the §5 layouts: D (upper triangular, d1..d6) and T_g (column-major t1..t9)
_UPPER_BASIS = np.stack([upper_triangular_from_vector(np.eye(6)[k]) for k in range(6)])
_TG_BASIS = np.stack([np.eye(9)[k].reshape(3, 3, order="F") for k in range(9)])


@dataclass
class ImuNoise:
    """Continuous-time IMU noise densities (CONVENTIONS §3; Kalibr / EuRoC sensor.yaml)."""

    gyro_noise_density: float  # σ_g  [rad/s/√Hz]
    gyro_random_walk: float  # σ_wg [rad/s²/√Hz]
    accel_noise_density: float  # σ_a  [m/s²/√Hz]
    accel_random_walk: float  # σ_wa [m/s³/√Hz]


@dataclass
class ImuPreintegration:
    """One interval's preintegrated motion, its linearization point, Jacobians and covariance.

    ``jacobians[name]`` is (9, dim): rows ``[δθ (right tangent of dR), δp, δv]`` w.r.t. block
    ``name`` ("b_g", "b_a", or an effect of :data:`IMU_EFFECTS`). ``cov`` is the 15×15 covariance
    of ``[δθ, δp, δv, δb_g, δb_a]`` (R-VIO2 eq. 18–19)."""

    dt: float  # t_{k+1} − t_k [s] (camera clock, = the IMU interval's length)
    dR: np.ndarray
    dp: np.ndarray
    dv: np.ndarray
    b_g: np.ndarray  # linearization point of the biases
    b_a: np.ndarray
    effect_values: dict[str, np.ndarray]  # linearization point of each enabled effect (factors.effects)
    jacobians: dict[str, np.ndarray]
    cov: np.ndarray
    h: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the sub-interval lengths [s]

    @property
    def effects(self) -> tuple[str, ...]:
        """The effects this preintegration carries Jacobians for."""
        return tuple(self.effect_values)


@dataclass(frozen=True)
class _Steps:
    """The sub-intervals of one IMU interval: sub-step ``n`` spans ``h[n]`` inside the sample
    segment ``[τ_a, τ_{a+1}]`` (``a = a[n]``) and its raw signal is ``x_a + μ (x_{a+1} − x_a)``."""

    a: np.ndarray  # (N,) index of the sample at the start of the segment holding each sub-step
    mu: np.ndarray  # (N,) weight of sample a+1 in the sub-step's mean signal
    h: np.ndarray  # (N,) sub-interval lengths [s]
    dh: np.ndarray  # (N,) ∂h/∂t_d
    dmu: np.ndarray  # (N,) ∂μ/∂t_d [1/s]

    def mean(self, x: np.ndarray) -> np.ndarray:
        """The mean interpolated signal of each sub-step, (N, 3), from the samples ``x`` (n, 3)."""
        xa = x[self.a]
        return xa + self.mu[:, None] * (x[self.a + 1] - xa)

    def mean_rate(self, x: np.ndarray) -> np.ndarray:
        """``∂mean/∂t_d`` of each sub-step, (N, 3)."""
        return self.dmu[:, None] * (x[self.a + 1] - x[self.a])


def _midpoint_steps(t_ns: np.ndarray, t0_cam_ns: int, t1_cam_ns: int, t_d: float) -> _Steps:
    """The sub-intervals of ``[t0 + t_d, t1 + t_d]`` cut at the sample stamps, their mean-signal weights and ``t_d`` derivatives (R-VIO2 eq. 11)."""
    t0_cam_ns, t1_cam_ns = int(t0_cam_ns), int(t1_cam_ns)
    name = f"[{t0_cam_ns}, {t1_cam_ns}] ns (camera clock) + t_d = {t_d:.9g} s"
    if t1_cam_ns <= t0_cam_ns:
        raise ValueError(f"IMU interval {name}: the end is not after the start")
    if t_ns.size == 0 or np.any(np.diff(t_ns) < 0):
        raise ValueError(f"IMU interval {name}: IMU stamps must be non-empty and non-decreasing")
    tau = (t_ns - t0_cam_ns) * 1e-9  # int64 difference first: exact, then seconds
    s0, s1 = float(t_d), (t1_cam_ns - t0_cam_ns) * 1e-9 + float(t_d)
    if tau[0] > s0 or tau[-1] < s1:
        raise ValueError(
            f"IMU samples [{int(t_ns[0])}, {int(t_ns[-1])}] ns do not cover the IMU interval {name} "
            f"= [{t0_cam_ns + s0 * 1e9:.0f}, {t0_cam_ns + s1 * 1e9:.0f}] ns (IMU clock) "
            f"(the interpolation needs a sample at or before the start and one at or after the end)")
    lo = int(np.searchsorted(tau, s0, side="right"))  # first sample after the start
    hi = int(np.searchsorted(tau, s1, side="left"))  # first sample at or after the end
    cuts = np.unique(np.concatenate([[s0], tau[lo:hi], [s1]]))  # distinct, sorted
    start, end = cuts[:-1], cuts[1:]
    # the segment [τ_a, τ_{a+1}] holding [start, end]: a = last sample at or before the start
    # (the later one of duplicates); no stamp lies inside (start, end), so τ_{a+1} ≥ end
    a = np.searchsorted(tau, start, side="right") - 1
    width = tau[a + 1] - tau[a]
    mu = 0.5 * ((start - tau[a]) + (end - tau[a])) / width
    N = start.size
    dh, dmu = np.zeros(N), np.zeros(N)
    dmu[0] += 0.5 / width[0]  # the start moves with t_d ...
    dmu[-1] += 0.5 / width[-1]  # ... and so does the end
    if N > 1:
        dh[0], dh[-1] = -1.0, 1.0
    return _Steps(a=a, mu=mu, h=end - start, dh=dh, dmu=dmu)


def _corrected(calib: Calibration, gyro, accel, b_g, b_a):
    """``a = R_aIᵀ D_a (a_m − b_a)``, ``ω = D_w (ω_m − b_g − T_g a)`` and their raw parts (self-calibration paper eqs. 14–15)."""
    a_raw = accel - b_a
    a = a_raw @ (calib.R_aI.T @ calib.D_a).T
    w_raw = gyro - b_g - a @ calib.T_g.T
    return w_raw @ calib.D_w.T, a, w_raw, a_raw


def _signal_jacobians(calib: Calibration, w_raw, a_raw, a, effects, dgyro=None, daccel=None):
    """``∂[ω; a]/∂θ`` per sub-step (n, 6, P) for the blocks b_g, b_a, *effects, and the 6×6 bias part.

    ``dgyro``, ``daccel`` (n, 3): ``∂(mean raw signal)/∂t_d`` of each sub-step (zero when omitted)."""
    M_a = calib.R_aI.T @ calib.D_a  # a = M_a (a_m − b_a)
    K = calib.D_w @ calib.T_g  # ω depends on a through −K
    U_bias = np.zeros((6, 6))
    U_bias[0:3, 0:3] = -calib.D_w
    U_bias[0:3, 3:6] = K @ M_a
    U_bias[3:6, 3:6] = -M_a
    n = a.shape[0]
    blocks = [np.broadcast_to(U_bias, (n, 6, 6))]
    for name in effects:
        if name == "time_offset":  # the raw signal moves with t_d; the correction is affine in it
            dg = np.zeros((n, 3)) if dgyro is None else np.asarray(dgyro, dtype=float)
            da = np.zeros((n, 3)) if daccel is None else np.asarray(daccel, dtype=float) @ M_a.T
            dw = (dg - da @ calib.T_g.T) @ calib.D_w.T
            blocks.append(np.concatenate([dw, da], axis=1)[:, :, None])
        elif name == "gyro_intrinsics":  # ∂ω/∂d_k = E_k w_raw
            dw = np.einsum("kij,nj->nik", _UPPER_BASIS, w_raw)
            blocks.append(np.concatenate([dw, np.zeros((n, 3, 6))], axis=1))
        elif name == "accel_intrinsics":  # ∂a/∂d_k = R_aIᵀ E_k a_raw, ∂ω = −K ∂a
            da = np.einsum("ij,kjl,nl->nik", calib.R_aI.T, _UPPER_BASIS, a_raw)
            blocks.append(np.concatenate([-np.einsum("ij,njk->nik", K, da), da], axis=1))
        elif name == "gyro_g_sensitivity":  # ∂ω/∂t_k = −D_w E_k a
            dw = -np.einsum("ij,kjl,nl->nik", calib.D_w, _TG_BASIS, a)
            blocks.append(np.concatenate([dw, np.zeros((n, 3, 9))], axis=1))
        else:  # an IMU-term effect: its columns are added with its correction (_with_imu_terms)
            blocks.append(np.zeros((n, 6, get_effect(name).dim)))
    return np.concatenate(blocks, axis=2), U_bias


def _with_imu_terms(terms, W, A, U, U_bias, effects, offsets):
    """imu_model.with_imu_terms for ``terms`` (imu_model.imu_terms) and the signal Jacobians through it:
    ``U ← (I + Σ ∂δ/∂[ω; a]) U`` (every bias and effect column, and the noise's ``U_bias``, now per sub-step)
    plus each estimated term's ``∂δ/∂θ``."""
    n = W.shape[0]
    delta, J_signal, J_value = np.zeros((n, 6)), np.zeros((n, 6, 6)), {}
    for name, term, value in terms:
        d, J_s, J_v = term.correction(value, W, A, True)
        delta, J_signal = delta + d, J_signal + J_s
        J_value[name] = J_v
    M = np.eye(6) + J_signal
    U = M @ U
    for i, name in enumerate(BIAS_BLOCKS + effects):
        if name in J_value:
            U[:, :, offsets[i]:offsets[i + 1]] += J_value[name]
    return W + delta[:, :3], A + delta[:, 3:], U, M @ U_bias


def _check_effects(effects) -> tuple[str, ...]:
    """The enabled effects, deduplicated, in order; ValueError for one this term does not take."""
    out = []
    for name in ((effects,) if isinstance(effects, str) else effects):
        get_effect(name)  # UnknownEffect (a ValueError) for a name outside CONVENTIONS §5
        if name not in IMU_EFFECTS:
            raise ValueError(f"effect {name!r} does not enter the IMU term (it takes: {', '.join(IMU_EFFECTS)})")
        if name not in out:
            out.append(name)
    return tuple(out)


def preintegrate(t_ns, gyro, accel, t0_cam_ns: int, t1_cam_ns: int, calib: Calibration,
                 nominal: Calibration, b_g, b_a, noise: ImuNoise, effects=()) -> ImuPreintegration:
    """Preintegrate the IMU over image interval k in ``R_k``, with exact Jacobians and covariance (R-VIO eq. 11–15, R-VIO2 eq. 11–19)."""
    effects = _check_effects(effects)
    t_ns = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    steps = _midpoint_steps(t_ns, t0_cam_ns, t1_cam_ns, calib.t_d)
    gyro = np.asarray(gyro, dtype=float).reshape(-1, 3)
    accel = np.asarray(accel, dtype=float).reshape(-1, 3)
    return _integrate(steps.mean(gyro), steps.mean(accel), steps.h, steps.dh, steps.mean_rate(gyro),
                      steps.mean_rate(accel), (int(t1_cam_ns) - int(t0_cam_ns)) * 1e-9, calib, nominal,
                      b_g, b_a, noise, effects)


def _integrate(gyro, accel, hs, dhs, dgyro, daccel, dt: float, calib: Calibration, nominal: Calibration,
               b_g, b_a, noise: ImuNoise, effects: tuple[str, ...], kernel: bool | None = None) -> ImuPreintegration:
    """The recursion over sub-steps (a_eff = Exp(ω h/2) a, Euler step) with raw mean signals
    ``gyro``, ``accel`` (N, 3), lengths ``hs`` and the ``t_d`` derivatives ``dhs``, ``dgyro``,
    ``daccel`` of both (the scheme's core). ``kernel``: the recursion compiled
    (factors/imu_kernel.py; default: when numba is there), else numpy."""
    b_g = np.asarray(b_g, dtype=float).reshape(3)
    b_a = np.asarray(b_a, dtype=float).reshape(3)
    hs = np.asarray(hs, dtype=float).reshape(-1)
    W, A, w_raw, a_raw = _corrected(calib, gyro, accel, b_g, b_a)
    U, U_bias = _signal_jacobians(calib, w_raw, a_raw, A, effects, dgyro, daccel)
    dims = [3, 3] + [get_effect(e).dim for e in effects]
    offsets = np.concatenate([[0], np.cumsum(dims)])
    terms = imu_terms(calib, effects)
    if terms:  # an IMU-term effect: the numpy recursion (the compiled one takes one U_bias)
        W, A, U, U_bias = _with_imu_terms(terms, W, A, U, U_bias, effects, offsets)
        kernel = False
    i_td = offsets[2 + effects.index("time_offset")] if "time_offset" in effects else None

    N, P = hs.size, offsets[-1]
    q_noise = np.array([noise.gyro_noise_density ** 2] * 3 + [noise.accel_noise_density ** 2] * 3)
    q_bias = np.array([noise.gyro_random_walk ** 2] * 3 + [noise.accel_random_walk ** 2] * 3)
    if kernel is None:
        kernel = imu_kernel.available()
    if kernel:
        R, p, v, J, cov = imu_kernel.recursion(W, A, hs, np.asarray(dhs, dtype=float).reshape(-1),
                                               np.ascontiguousarray(U), U_bias, q_noise, q_bias,
                                               -1 if i_td is None else int(i_td))
        return _preintegration(dt, R, p, v, b_g, b_a, J, cov, hs, offsets, effects, calib, nominal)
    h1, h2 = hs[:, None, None], 0.5 * hs[:, None, None] ** 2
    phis = W * hs[:, None]
    G = so3.exp(0.5 * phis)  # Exp(ω h/2): the rotation from the sub-step's start to its middle
    E = G @ G  # Exp(ω h)
    Jrs = so3.right_jacobian(np.concatenate([phis, 0.5 * phis]))
    Jr, Jr2 = Jrs[:N], Jrs[N:]  # J_r(ω h), J_r(ω h/2)
    Ae = np.einsum("nij,nj->ni", G, A)  # a_eff = Exp(ω h/2) a: the mid-sub-step force, start frame
    # the nominal recursion; ΔR first (sequential), then Δv, Δp by cumulative sums
    Rs = np.empty((N + 1, 3, 3))
    Rs[0] = _I3
    for n in range(N):
        Rs[n + 1] = Rs[n] @ E[n]
    Rn = Rs[:-1]  # ΔR at the start of each sub-step
    Ra = np.einsum("nij,nj->ni", Rn, Ae)  # ΔR a_eff
    vs = np.concatenate([np.zeros((1, 3)), np.cumsum(hs[:, None] * Ra, axis=0)])
    p = np.sum(hs[:, None] * vs[:-1] + 0.5 * hs[:, None] ** 2 * Ra, axis=0)

    # linearized step in (δθ, δp, δv) and its input matrix (R-VIO eq. 13, discrete and exact)
    RS = Rn @ so3.skew(Ae)  # ΔR ⌊a_eff×⌋
    # ∂(ΔR a_eff)/∂a = ΔR G; ∂(ΔR a_eff)/∂ω: Exp((ω+δω) h/2) a ≈ G Exp(½h J_r(ω h/2) δω) a
    # = a_eff − ½h G ⌊a×⌋ J_r(ω h/2) δω, and G ⌊a×⌋ J_r(ω h/2) = ⌊a_eff×⌋ G J_r(ω h/2) = ⌊a_eff×⌋ J_r(ω h/2)ᵀ
    Rw = -0.5 * h1 * RS @ np.swapaxes(Jr2, 1, 2)
    RG = Rn @ G
    F = np.zeros((N, 15, 15))
    F[:, 0:3, 0:3] = np.swapaxes(E, 1, 2)
    F[:, 3:6, 0:3] = -h2 * RS
    F[:, 6:9, 0:3] = -h1 * RS
    F[:, 3:6, 6:9] = h1 * _I3
    F[:, range(3, 15), range(3, 15)] = 1.0
    B = np.zeros((N, 9, 6))  # ∂(δθ, δp, δv)/∂(ω, a)
    B[:, 0:3, 0:3] = h1 * Jr
    B[:, 3:6, 0:3] = h2 * Rw
    B[:, 6:9, 0:3] = h1 * Rw
    B[:, 3:6, 3:6] = h2 * RG
    B[:, 6:9, 3:6] = h1 * RG
    Cin = B @ U  # (N, 9, P): what each sub-step adds to the parameter Jacobians
    if i_td is not None:  # + ∂(step)/∂h · ∂h/∂t_d at the old state (first and last sub-step only)
        # ∂(ΔR a_eff)/∂h = ½ ΔR G (ω × a) = ½ ΔR (ω × a_eff) = −½ ΔR ⌊a_eff×⌋ ω
        Rwa = -0.5 * np.einsum("nij,nj->ni", RS, W)
        Cin[:, :, i_td] += dhs[:, None] * np.concatenate(
            [W, vs[:-1] + hs[:, None] * Ra + 0.5 * hs[:, None] ** 2 * Rwa, Ra + hs[:, None] * Rwa], axis=1)

    # covariance (R-VIO2 eq. 18): white noise σ²/h per sub-step through the corrected signal,
    # [δω; δa] = U_bias [n_g; n_a]; bias errors drive the state through B U_bias; random walk σ_w² h
    F[:, 0:9, 9:15] = B @ U_bias
    Q = np.zeros((N, 15, 15))
    Q[:, :9, :9] = B @ (U_bias @ np.diag(q_noise) @ np.swapaxes(U_bias, -1, -2)) @ np.swapaxes(B, 1, 2) / h1
    Q[:, range(9, 15), range(9, 15)] = q_bias * hs[:, None]

    J = np.zeros((9, P))
    cov = np.zeros((15, 15))
    for n in range(N):
        J = F[n, :9, :9] @ J + Cin[n]
        cov = F[n] @ cov @ F[n].T + Q[n]
    return _preintegration(dt, Rs[-1], p, vs[-1], b_g, b_a, J, cov, hs, offsets, effects, calib, nominal)


def _preintegration(dt, R, p, v, b_g, b_a, J, cov, hs, offsets, effects, calib, nominal) -> ImuPreintegration:
    """The recursion's result as an ImuPreintegration (Jacobian blocks split by parameter block)."""
    jac = {name: J[:, offsets[i]:offsets[i + 1]].copy() for i, name in enumerate(BIAS_BLOCKS + effects)}
    values = {name: get_effect(name).value(calib, nominal) for name in effects}
    return ImuPreintegration(dt=dt, dR=R, dp=p, dv=v,
                             b_g=b_g, b_a=b_a, effect_values=values, jacobians=jac,
                             cov=0.5 * (cov + cov.T), h=hs)


def _as_matrix(R) -> np.ndarray:
    return np.asarray(R.matrix() if hasattr(R, "matrix") else R, dtype=float)


def _deltas(pre: ImuPreintegration, b_g0, b_a0, effect_values) -> dict[str, np.ndarray]:
    """``δθ_b`` = value − linearization value for every block of ``pre``."""
    effect_values = dict(effect_values or {})
    extra = set(effect_values) - set(pre.effect_values)
    if extra:
        raise ValueError(f"effect(s) {sorted(extra)} were not enabled when preintegrating "
                         f"(enabled: {list(pre.effect_values)})")
    out = {"b_g": np.asarray(b_g0, dtype=float).reshape(3) - pre.b_g,
           "b_a": np.asarray(b_a0, dtype=float).reshape(3) - pre.b_a}
    for name, lin in pre.effect_values.items():
        out[name] = np.asarray(effect_values.get(name, lin), dtype=float).reshape(lin.shape) - lin
    return out


def corrected_delta(pre: ImuPreintegration, b_g0, b_a0, effect_values=None):
    """First-order corrected ``(ΔR, Δp, Δv, φ)``: ``ΔR = dR Exp(Σ J_R δθ_b)``, ``Δp = dp + Σ J_p δθ_b`` (Forster et al. eq. 44)."""
    deltas = _deltas(pre, b_g0, b_a0, effect_values)
    c = sum(pre.jacobians[b] @ d for b, d in deltas.items())
    return pre.dR @ so3.exp(c[0:3]), pre.dp + c[3:6], pre.dv + c[6:9], c[0:3]


def imu_residual(pre: ImuPreintegration, g_Rk, v_Ik, b_g0, b_a0, R_rel, p_rel, v_Ik1, b_g1, b_a1,
                 effect_values: Mapping[str, np.ndarray] | None = None, jacobians: bool = True):
    """Unwhitened 15-residual of docs/conventions.md and its Jacobians (R-VIO2 eq. 16–17, in right perturbations)."""
    g = np.asarray(g_Rk, dtype=float).reshape(3)
    v0 = np.asarray(v_Ik, dtype=float).reshape(3)
    v1 = np.asarray(v_Ik1, dtype=float).reshape(3)
    R_rel = _as_matrix(R_rel)
    dR, dp, dv, phi = corrected_delta(pre, b_g0, b_a0, effect_values)
    T = pre.dt
    r_R = so3.log(dR.T @ R_rel)
    Rv1 = R_rel @ v1
    r = np.concatenate([
        r_R,
        np.asarray(p_rel, dtype=float).reshape(3) - (v0 * T + 0.5 * T * T * g + dp),
        Rv1 - (v0 + g * T + dv),
        np.asarray(b_g1, dtype=float).reshape(3) - np.asarray(b_g0, dtype=float).reshape(3),
        np.asarray(b_a1, dtype=float).reshape(3) - np.asarray(b_a0, dtype=float).reshape(3),
    ])
    if not jacobians:
        return r, {}
    Jri = so3.right_jacobian_inverse(r_R)
    C = np.zeros((15, 9))  # ∂r/∂(correction c = Σ J_b δθ_b)
    C[0:3, 0:3] = -Jri @ so3.exp(r_R).T @ so3.right_jacobian(phi)
    C[3:6, 3:6] = -_I3
    C[6:9, 6:9] = -_I3
    Jd = {}
    Z = np.zeros((15, 3))
    Jd["g"] = Z.copy()
    Jd["g"][3:6] = -0.5 * T * T * _I3
    Jd["g"][6:9] = -T * _I3
    Jd["v0"] = Z.copy()
    Jd["v0"][3:6] = -T * _I3
    Jd["v0"][6:9] = -_I3
    Jd["b_g0"] = C @ pre.jacobians["b_g"]
    Jd["b_g0"][9:12] -= _I3
    Jd["b_a0"] = C @ pre.jacobians["b_a"]
    Jd["b_a0"][12:15] -= _I3
    Jd["R_rel"] = Z.copy()
    Jd["R_rel"][0:3] = Jri
    Jd["R_rel"][6:9] = -R_rel @ so3.skew(v1)
    Jd["p_rel"] = Z.copy()
    Jd["p_rel"][3:6] = _I3
    Jd["v1"] = Z.copy()
    Jd["v1"][6:9] = R_rel
    Jd["b_g1"] = Z.copy()
    Jd["b_g1"][9:12] = _I3
    Jd["b_a1"] = Z.copy()
    Jd["b_a1"][12:15] = _I3
    for name in pre.effect_values:
        Jd[name] = C @ pre.jacobians[name]
    return r, Jd


def whiten(r, J: Mapping[str, np.ndarray], cov):
    """``L⁻¹ r`` and ``L⁻¹ J`` with ``cov = L Lᵀ``: the square-root cost term (R-VIO2 eq. 20–21)."""
    L = np.linalg.cholesky(np.asarray(cov, dtype=float))
    keys = list(J)
    stacked = np.column_stack([np.asarray(r, dtype=float).reshape(-1, 1)] + [J[k] for k in keys])
    out = np.linalg.solve(L, stacked)
    cols = np.cumsum([1] + [J[k].shape[1] for k in keys])
    return out[:, 0], {k: out[:, cols[i]:cols[i + 1]] for i, k in enumerate(keys)}
