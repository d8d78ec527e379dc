"""Why a landmark was not used: the summary.json ``skipped`` counters of the camera (both estimators)."""
from __future__ import annotations

from factors.camera_term import LandmarkRejected

SKIP_REASONS = ("single_observation", "behind_camera", "small_parallax", "non_finite", "not_converged",
                "chi2_gate", "outside_window", "track_end_outlier", "robust_outlier")


def skip_reason(err: LandmarkRejected) -> str:
    """The summary.json counter a rejected landmark goes to."""
    text = str(err)
    for word, key in (("parallax", "small_parallax"), ("behind", "behind_camera"), ("observation", "single_observation"),
                      ("non-finite", "non_finite"), ("undistorted", "non_finite")):
        if word in text:
            return key
    return "not_converged"
