"""Trajectories as ``GroundTruth``: exact int-ns association, subsetting, and evo conversion.

A "trajectory" here is any object with ``t_ns`` (N,) int64, ``p`` (N,3) = p_G_I and
``q_wxyz`` (N,4) Hamilton quaternion of R_GI (CONVENTIONS §1), e.g. ``types.GroundTruth``.
Stamps are compared as int64 nanoseconds only; float seconds are used solely inside evo,
always relative to a common integer ``t0_ns`` so that no precision is lost.
"""
from __future__ import annotations

import numpy as np
from evo.core.trajectory import PoseTrajectory3D
from scipy.spatial.transform import Rotation

from rvio2_gtsam.types import GroundTruth

DEFAULT_MAX_DIFF_NS = 1_000_000
"""Default association tolerance: 1 ms (below half a period of 200 Hz ground truth)."""


def rotations_from_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    """(N,4) Hamilton wxyz quaternions (normalized here) -> (N,3,3) rotation matrices."""
    q = np.asarray(q_wxyz, dtype=float).reshape(-1, 4)
    return Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()


def wxyz_from_rotations(R: np.ndarray) -> np.ndarray:
    """(N,3,3) rotation matrices -> (N,4) Hamilton wxyz quaternions with w >= 0."""
    q_xyzw = Rotation.from_matrix(np.asarray(R, dtype=float).reshape(-1, 3, 3)).as_quat()
    q = q_xyzw[:, [3, 0, 1, 2]]
    return q * np.where(q[:, :1] < 0.0, -1.0, 1.0)


def make_trajectory(t_ns: np.ndarray, p: np.ndarray, R_or_q: np.ndarray) -> GroundTruth:
    """Build a ``GroundTruth`` from stamps, positions and either (N,3,3) rotations or (N,4) wxyz."""
    R_or_q = np.asarray(R_or_q, dtype=float)
    q = wxyz_from_rotations(R_or_q) if R_or_q.ndim == 3 else R_or_q.reshape(-1, 4).copy()
    return GroundTruth(
        t_ns=np.asarray(t_ns, dtype=np.int64).copy(),
        p=np.asarray(p, dtype=float).reshape(-1, 3).copy(),
        q_wxyz=q,
    )


def subset(traj, idx: np.ndarray) -> GroundTruth:
    """Rows ``idx`` of a trajectory as a new ``GroundTruth`` (v / b_w / b_a kept when present)."""
    idx = np.asarray(idx, dtype=np.int64)

    def take(a):
        return None if a is None else np.asarray(a)[idx].copy()

    return GroundTruth(
        t_ns=np.asarray(traj.t_ns, dtype=np.int64)[idx].copy(),
        p=np.asarray(traj.p, dtype=float)[idx].copy(),
        q_wxyz=np.asarray(traj.q_wxyz, dtype=float)[idx].copy(),
        v=take(getattr(traj, "v", None)),
        b_w=take(getattr(traj, "b_w", None)),
        b_a=take(getattr(traj, "b_a", None)),
    )


def associate(
    t_a_ns: np.ndarray, t_b_ns: np.ndarray, max_diff_ns: int = DEFAULT_MAX_DIFF_NS
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one nearest-stamp pairs ``(idx_a, idx_b)`` with ``|t_a - t_b| <= max_diff_ns``, in int64.

    Each stamp is used at most once; closer pairs win (ties: earlier a, then earlier b).
    The result is sorted by ``idx_a``. ``max_diff_ns=0`` means exact equality.
    """
    t_a = np.asarray(t_a_ns)
    t_b = np.asarray(t_b_ns)
    if not (np.issubdtype(t_a.dtype, np.integer) and np.issubdtype(t_b.dtype, np.integer)):
        raise TypeError("associate: stamps must be integer nanoseconds (int64), not floats")
    t_a = t_a.astype(np.int64).ravel()
    t_b = t_b.astype(np.int64).ravel()
    max_diff_ns = int(max_diff_ns)
    if max_diff_ns < 0:
        raise ValueError("associate: max_diff_ns must be >= 0")
    empty = np.zeros(0, dtype=np.int64)
    if t_a.size == 0 or t_b.size == 0:
        return empty, empty.copy()

    order_b = np.argsort(t_b, kind="stable")
    sorted_b = t_b[order_b]
    pos = np.searchsorted(sorted_b, t_a)  # first b >= a
    cand_a, cand_b = [], []
    # For one-to-one matching, each a proposes its two nearest b neighbours on either side.
    for shift in (-2, -1, 0, 1):
        j = pos + shift
        ok = (j >= 0) & (j < sorted_b.size)
        cand_a.append(np.nonzero(ok)[0])
        cand_b.append(order_b[j[ok]])
    ca = np.concatenate(cand_a)
    cb = np.concatenate(cand_b)
    diff = np.abs(t_a[ca] - t_b[cb])  # exact int64 arithmetic
    keep = diff <= max_diff_ns
    ca, cb, diff = ca[keep], cb[keep], diff[keep]
    order = np.lexsort((cb, ca, diff))
    used_a = np.zeros(t_a.size, dtype=bool)
    used_b = np.zeros(t_b.size, dtype=bool)
    out_a, out_b = [], []
    for k in order:
        a, b = ca[k], cb[k]
        if used_a[a] or used_b[b]:
            continue
        used_a[a] = used_b[b] = True
        out_a.append(a)
        out_b.append(b)
    out_a = np.asarray(out_a, dtype=np.int64)
    out_b = np.asarray(out_b, dtype=np.int64)
    s = np.argsort(out_a, kind="stable")
    return out_a[s], out_b[s]


def associate_trajectories(
    estimate, truth, max_diff_ns: int = DEFAULT_MAX_DIFF_NS
) -> tuple[GroundTruth, GroundTruth, np.ndarray, np.ndarray]:
    """Matched ``(estimate_sub, truth_sub, idx_est, idx_truth)``; raises ``ValueError`` if none match."""
    idx_est, idx_truth = associate(estimate.t_ns, truth.t_ns, max_diff_ns)
    if idx_est.size == 0:
        raise ValueError(
            f"no estimate stamp is within {max_diff_ns} ns of a ground-truth stamp"
        )
    return subset(estimate, idx_est), subset(truth, idx_truth), idx_est, idx_truth


def to_evo(traj, t0_ns: int | None = None, name: str | None = None) -> PoseTrajectory3D:
    """``GroundTruth`` -> evo ``PoseTrajectory3D`` with float seconds ``(t_ns - t0_ns)·1e-9``.

    ``t0_ns`` defaults to the first stamp; it is kept in ``meta["t0_ns"]`` for ``from_evo``.
    """
    t_ns = np.asarray(traj.t_ns, dtype=np.int64)
    t0 = int(t_ns[0]) if t0_ns is None else int(t0_ns)
    seconds = (t_ns - np.int64(t0)).astype(float) * 1e-9
    return PoseTrajectory3D(
        positions_xyz=np.asarray(traj.p, dtype=float).copy(),
        orientations_quat_wxyz=np.asarray(traj.q_wxyz, dtype=float).copy(),
        timestamps=seconds,
        meta={"t0_ns": t0},
        name=name,
    )


def from_evo(traj: PoseTrajectory3D, t0_ns: int | None = None) -> GroundTruth:
    """evo ``PoseTrajectory3D`` -> ``GroundTruth``; stamps ``t0_ns + round(t·1e9)`` (t0 from meta, else 0)."""
    t0 = int(traj.meta.get("t0_ns", 0)) if t0_ns is None else int(t0_ns)
    t_ns = np.int64(t0) + np.round(np.asarray(traj.timestamps, dtype=float) * 1e9).astype(np.int64)
    return GroundTruth(
        t_ns=t_ns,
        p=np.asarray(traj.positions_xyz, dtype=float).copy(),
        q_wxyz=np.asarray(traj.orientations_quat_wxyz, dtype=float).copy(),
    )


def interpolate(traj, t_ns) -> GroundTruth:
    """``traj`` at the stamps ``t_ns`` (inside its span): slerp on rotations, linear on positions.
    Used to compare an estimate at image times with ground truth sampled at IMU times."""
    from scipy.spatial.transform import Rotation, Slerp

    t_ns = np.asarray(t_ns, dtype=np.int64)
    base = int(traj.t_ns[0])
    t = (np.asarray(traj.t_ns) - base) * 1e-9
    tq = (t_ns - base) * 1e-9
    inside = (tq >= t[0]) & (tq <= t[-1])
    tq = tq[inside]
    R = Slerp(t, Rotation.from_quat(np.asarray(traj.q_wxyz)[:, [1, 2, 3, 0]]))(tq)
    p = np.column_stack([np.interp(tq, t, traj.p[:, i]) for i in range(3)])
    return GroundTruth(t_ns=t_ns[inside], p=p, q_wxyz=R.as_quat()[:, [3, 0, 1, 2]])
