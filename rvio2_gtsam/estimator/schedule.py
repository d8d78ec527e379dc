"""When each landmark enters the estimators (R-VIO2 §III-C, as in its implementation): a track is
used when it ends or reaches the window length; a longer track is split into consecutive
sub-tracks, each its own landmark; a track that skips an image is split there too. Both the
smoother and the filter read this one schedule, so they see the same terms at the same step."""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from ..types import ImageStamps, Tracks


@dataclass
class LandmarkTrack:
    """One landmark's observations: image indices (consecutive, increasing) and raw pixels."""

    feature_id: int
    part: int  # sub-track number of this feature id
    images: np.ndarray  # (M,) indices into the image stamps
    uv: np.ndarray  # (M,2)
    chain_end: int = -1  # last image of the chain of relative poses the term uses (-1: images[-1])

    @property
    def chain(self) -> np.ndarray:
        """The image indices of the term's chain of poses: the track's images, and with a delayed
        schedule the next image too (whose pose the rolling shutter interpolates towards)."""
        end = int(self.images[-1]) if self.chain_end < 0 else int(self.chain_end)
        return np.arange(int(self.images[0]), end + 1)


def rolling_shutter_delay(model) -> int:
    """1 when the model holds a rolling shutter (nominal readout time or the effect), else 0.

    With a rolling shutter every observation's pose lies between its frame and the next
    (CONVENTIONS §2). A track processed at its last image has no next frame there, and the camera
    term must extrapolate the last interval: measured on 8 s of simulated handheld data with a
    30 ms readout and the true t_r, the last observations' residual RMS was 1.09 px against 0.96
    for the others (0.85 vs 0.93 with a global shutter) and χ²/dof 1.114. Processing each track one
    image later lets every observation interpolate."""
    return int(model.nominal.t_r != 0 or "rolling_shutter" in model.effects)


def landmark_schedule(tracks: Tracks, images: ImageStamps, window: int, delay: int = 0) -> dict[int, list[LandmarkTrack]]:
    """``{k: [tracks to process after adding image k]}``; single observations are kept (and
    rejected by the estimators, which count them). ``delay`` = 1: each track is processed one image
    after its last observation, with the chain extended to that image, and split at ``window − 1``
    images so that its chain fits the window (see :func:`rolling_shutter_delay`)."""
    index = np.searchsorted(images.t_ns, tracks.t_ns)
    order = np.lexsort((index, tracks.feature_id))
    fid, idx, uv = tracks.feature_id[order], index[order], tracks.uv[order]
    out: dict[int, list[LandmarkTrack]] = {}
    starts = np.flatnonzero(np.r_[True, np.diff(fid) != 0])
    for s, e in zip(starts, np.r_[starts[1:], len(fid)]):
        k, pts = idx[s:e], uv[s:e]
        breaks = np.flatnonzero(np.diff(k) != 1) + 1  # a skipped image ends a sub-track
        part = 0
        for seg_k, seg_uv in zip(np.split(k, breaks), np.split(pts, breaks)):
            length = window - delay
            for c in range(0, len(seg_k), length):
                ims = seg_k[c:c + length]
                last = int(ims[-1]) + delay
                if last >= len(images):
                    continue  # its chain would end after the last image
                lt = LandmarkTrack(int(fid[s]), part, ims, seg_uv[c:c + length], chain_end=last)
                out.setdefault(last, []).append(lt)
                part += 1
    return out


def rest_steps(images: ImageStamps, init, t_d: float) -> set[int]:
    """The images after the first (``init.k0``) whose IMU time ``t_k + t_d`` is inside the rest the
    initialization found (``init.rest``): the steps that get the zero-velocity term
    (factors/zero_velocity.py). Empty without a rest (``--init groundtruth``/``sampled``)."""
    rest = getattr(init, "rest", None)
    if rest is None:
        return set()
    t_imu = images.t_ns + int(round(t_d * 1e9))
    return {int(k) for k in np.flatnonzero((t_imu >= rest.t0_ns) & (t_imu <= rest.t1_ns)) if k > init.k0}


@lru_cache(maxsize=8)
def _chi2_2_quantile(q: float) -> float:
    """The χ²(2) quantile ``q`` (rvio2_gtsam.chi2: once per value, not per landmark)."""
    from .. import chi2

    return float(chi2.ppf(q, 2))


OBSERVATION_GATE = 0.999  # χ²(2) quantile: an end observation of a track beyond it is dropped (trim_track_ends)
MIN_TRIMMED_OBSERVATIONS = 3


def observation_gate() -> float:
    """The squared whitened residual of an end observation beyond which ``trim_track_ends`` drops it."""
    return _chi2_2_quantile(OBSERVATION_GATE)


def end_to_drop(track: LandmarkTrack, r) -> int | None:
    """The end observation ``trim_track_ends`` drops from ``track`` given its whitened residual ``r``
    (2M,): 0 (first), −1 (last) or None."""
    if len(track.images) <= MIN_TRIMMED_OBSERVATIONS:
        return None
    e = np.sum(np.reshape(r, (-1, 2)) ** 2, axis=1)
    worst = int(np.argmax(e))
    if e[worst] <= observation_gate() or worst not in (0, len(e) - 1):
        return None
    return 0 if worst == 0 else -1


def without_end(track: LandmarkTrack, end: int) -> LandmarkTrack:
    """``track`` without its first (``end`` 0) or last (−1) observation; the chain of poses is unchanged."""
    keep = slice(1, None) if end == 0 else slice(0, -1)
    return replace(track, images=track.images[keep], uv=track.uv[keep], chain_end=int(track.chain[-1]))


def observation_range(track: LandmarkTrack, start: int, stop: int) -> LandmarkTrack:
    """``track`` with its observations ``start:stop`` (``without_end`` repeated at either end); the chain
    of poses is unchanged."""
    if start == 0 and stop == len(track.images):
        return track
    return replace(track, images=track.images[start:stop], uv=track.uv[start:stop], chain_end=int(track.chain[-1]))


def trim_track_ends(track: LandmarkTrack, whitened_residual) -> tuple[LandmarkTrack, int]:
    """Drop the first or last observation of a track while it is the track's worst and its squared
    whitened residual (at the triangulated landmark) exceeds the χ²(2) ``OBSERVATION_GATE`` quantile,
    keeping at least ``MIN_TRIMMED_OBSERVATIONS``. Real tracks fail at their ends: on EuRoC V1_01 with
    EqVIO's tracks, residuals above 1.5 px are 17 % of first and 19 % of last observations against 7 %
    in the middle (a new corner settles, a lost one slides). ``whitened_residual(track)`` returns the
    (2M,) residual in units of σ (or raises). Returns the kept track and the number dropped; the
    chain of poses (``chain_end``) is unchanged."""
    dropped = 0
    r = whitened_residual(track)  # the last call is always for the returned track (callers may cache it)
    while (end := end_to_drop(track, r)) is not None:
        track = without_end(track, end)
        dropped += 1
        r = whitened_residual(track)
    return track, dropped
