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


def landmark_schedule(tracks: Tracks, images: ImageStamps, window: int) -> dict[int, list[LandmarkTrack]]:
    """``{k: [tracks to process after adding image k]}``; single observations are kept (and
    rejected by the estimators, which count them)."""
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
            for c in range(0, len(seg_k), window):
                lt = LandmarkTrack(int(fid[s]), part, seg_k[c:c + window], seg_uv[c:c + window])
                out.setdefault(int(lt.images[-1]), []).append(lt)
                part += 1
    return out
