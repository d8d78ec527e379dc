"""The one time axis of every figure, of diagnosis.json and of summary.json: seconds since the data set's
first image (a data set without a camera: since its first IMU sample). The estimators record the origin
in their result (``extra["time_origin_ns"]`` and ``extra["time_origin"]``, :func:`record`), so that a
figure drawn from a result alone uses the same origin as the rest of the report."""
from __future__ import annotations

import numpy as np


def origin(dataset) -> tuple[int, str]:
    """``(t_ns, what)``: the data set's first image stamp, or its first IMU sample without images."""
    if dataset.images is not None and len(dataset.images.t_ns):
        return int(dataset.images.t_ns[0]), "the first image"
    return int(dataset.imu.t_ns[0]), "the first IMU sample"


def record(dataset) -> dict:
    """The result extras that carry the origin (:func:`of_result` reads them)."""
    t_ns, what = origin(dataset)
    return {"time_origin_ns": t_ns, "time_origin": what}


def of_result(result) -> tuple[int, str]:
    """The origin a result recorded; a result without one (built by hand): its first step."""
    extra = getattr(result, "extra", None) or {}
    if "time_origin_ns" in extra:
        return int(extra["time_origin_ns"]), str(extra["time_origin"])
    return int(result.t_ns[0]) if len(result.t_ns) else 0, "the first estimated image"


def seconds(t_ns, result) -> np.ndarray:
    """Stamps [ns] as seconds on the result's axis."""
    return (np.asarray(t_ns, dtype=np.int64) - of_result(result)[0]) * 1e-9


def step_seconds(steps, result) -> np.ndarray:
    """Image indices of the data set (a landmark's or the IMU term's ``step``) as seconds on the axis:
    the stamps of the result's rows, which run from its first image ``extra["first_image"]`` on."""
    steps = np.asarray(steps, dtype=np.int64)
    if not len(result.t_ns) or not steps.size:
        return np.zeros(steps.shape)
    k0 = int((getattr(result, "extra", None) or {}).get("first_image", int(steps.min()) if steps.size else 0))
    idx = np.clip(steps - k0, 0, len(result.t_ns) - 1)
    return seconds(np.asarray(result.t_ns)[idx], result)


def label(result_or_what) -> str:
    """The axis label: ``time since the first image [s]``."""
    what = result_or_what if isinstance(result_or_what, str) else of_result(result_or_what)[1]
    return f"time since {what} [s]"
