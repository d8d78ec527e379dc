"""When each landmark enters the estimators (R-VIO2 §III-C, as in its implementation): a track is
used when it ends or reaches the window length; a longer track is split into consecutive
sub-tracks, each its own landmark; a track that skips an image is split there too. Both the
smoother and the filter read this one schedule, so they see the same terms at the same step."""
from __future__ import annotations

from dataclasses import dataclass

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
