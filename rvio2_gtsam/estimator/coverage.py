"""How much of a data set an estimator can use, and how much it used: the images and aiding measurements
inside the IMU's span, and after a run the images it estimated. A run that used less than it was given
says so (the terminal and summary.json ``data_use``); one that can use nothing is refused before any work.

The IMU carries the state between measurements, so a camera image or an aiding measurement stamped
before the first IMU sample or after the last one cannot be used. Stamps of the sensors that do not
overlap at all are almost always a clock error (a shifted or wrongly scaled stamp column), never data.
"""
from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..types import Dataset


def _span(t_ns) -> tuple[float, float]:
    return float(t_ns[0]) * 1e-9, float(t_ns[-1]) * 1e-9


def before_run(dataset: Dataset, imu_only: bool = False, strict: bool = True) -> dict:
    """The measurements inside the IMU's span, per sensor: ``{"images": {"given", "inside_imu", "before_imu",
    "after_imu"}, "tracks": {"observations"}, "<aiding sensor>": {...}}``. DataError when a camera data set
    has no observation in its tracks or no image inside the IMU's span, and ``imu_only`` is not set (the
    message names the file and the two spans); ``strict=False``: counts only, never an error."""
    from ..io.euroc import mav0_folder

    imu_lo, imu_hi = int(dataset.imu.t_ns[0]), int(dataset.imu.t_ns[-1])
    try:  # for the messages only: a data set built in memory has no folder
        mav0 = mav0_folder(dataset.root) if dataset.root is not None else None
    except (DataError, TypeError):
        mav0 = None
    out: dict = {"imu": {"samples": int(len(dataset.imu.t_ns)), "span_s": [0.0, (imu_hi - imu_lo) * 1e-9]}}

    def count(t_ns) -> dict:
        t = np.asarray(t_ns, dtype=np.int64)
        return {"given": int(t.size), "inside_imu": int(np.count_nonzero((t >= imu_lo) & (t <= imu_hi))),
                "before_imu": int(np.count_nonzero(t < imu_lo)), "after_imu": int(np.count_nonzero(t > imu_hi))}

    if dataset.camera_sensor is not None and dataset.images is not None and not imu_only:
        out["images"] = count(dataset.images.t_ns)
        n_obs = 0 if dataset.tracks is None else int(len(dataset.tracks.t_ns))
        out["tracks"] = {"observations": n_obs}
        where = (mav0 / "cam0") if mav0 is not None else None
        if n_obs == 0 and strict:
            raise DataError(None if where is None else where / "tracks.csv",
                            "no feature observation (the file has no rows): the run would have no camera "
                            "measurement (rvio2 track makes tracks from the images; --imu-only runs without the camera)")
        if out["images"]["inside_imu"] == 0 and out["images"]["given"] and strict:
            lo, hi = _span(dataset.images.t_ns)
            raise DataError(None if where is None else where / "data.csv",
                            f"no image stamp lies inside the IMU's span (images {lo:.3f}–{hi:.3f} s, IMU "
                            f"{imu_lo * 1e-9:.3f}–{imu_hi * 1e-9:.3f} s, on the stamps' own clock): the two "
                            "sensors' stamps do not overlap (a shifted or rescaled stamp column?)")
    for name, rec in dataset.aiding.items():
        if len(rec.measurements.t_ns):
            out[name] = count(rec.measurements.t_ns)
    return out


def after_run(use: dict, dataset: Dataset, t_ns) -> dict:
    """``use`` (:func:`before_run`) with the images the run estimated: ``images.estimated``, ``images.
    first_estimated_s`` / ``last_estimated_s`` (seconds on the report's axis, timebase) and ``images.unused``
    (images inside the IMU's span the run did not reach: before its start, e.g. a rest it initialized
    from, or after its end)."""
    out = {k: dict(v) for k, v in use.items()}
    img = out.get("images")
    if img is not None and len(t_ns):
        from .. import timebase

        t0 = timebase.origin(dataset)[0]
        img["estimated"] = int(len(t_ns))
        img["first_estimated_s"] = round((int(t_ns[0]) - t0) * 1e-9, 3)
        img["last_estimated_s"] = round((int(t_ns[-1]) - t0) * 1e-9, 3)
        stamps = np.asarray(dataset.images.t_ns, dtype=np.int64)
        inside = stamps[(stamps >= int(dataset.imu.t_ns[0])) & (stamps <= int(dataset.imu.t_ns[-1]))]
        img["unused_before_start"] = int(np.count_nonzero(inside < int(t_ns[0])))
        img["unused_after_end"] = int(np.count_nonzero(inside > int(t_ns[-1])))
    return out


def warnings(use: dict) -> list[str]:
    """One line per measurement the run could not use or did not reach (empty when it used everything
    it could: images before the start of a rest-initialized run are the rest, and are said only in
    ``data_use``)."""
    lines = []
    for name, c in use.items():
        if not isinstance(c, dict) or "given" not in c:
            continue
        outside = c["before_imu"] + c["after_imu"]
        if outside:
            what = "images" if name == "images" else f"{name} measurements"
            parts = [f"{c['before_imu']} before the first IMU sample"] if c["before_imu"] else []
            parts += [f"{c['after_imu']} after the last"] if c["after_imu"] else []
            lines.append(f"{outside} of {c['given']} {what} ({100 * outside / c['given']:.0f} %) lie outside the IMU's "
                         f"span and are not used ({', '.join(parts)})")
    img = use.get("images", {})
    if img.get("unused_after_end", 0) > 1:  # the last image may lack the IMU samples that reach it
        lines.append(f"the run ended {img['unused_after_end']} images before the last image inside the IMU's span "
                     f"(estimated {img['estimated']} images, {img['first_estimated_s']:.2f}–{img['last_estimated_s']:.2f} s)")
    return lines


def check_camera_used(dataset: Dataset, result) -> None:
    """DataError when a data set with a camera gave the run no camera measurement at all (every landmark
    skipped: the reasons, counted, in the message); a run on the IMU alone is asked for with --imu-only."""
    if getattr(dataset, "camera_sensor", None) is None or getattr(dataset, "images", None) is None:
        return
    chi2_dim = (result.chi2_by_term or {}).get("camera")
    if chi2_dim is not None and chi2_dim[1] > 0:
        return
    from ..io.euroc import mav0_folder

    try:
        where = mav0_folder(dataset.root) / "cam0" / "tracks.csv"
    except (DataError, TypeError):
        where = None
    reasons = ", ".join(f"{k} {v}" for k, v in sorted((result.skipped or {}).items(), key=lambda kv: -kv[1]) if v)
    raise DataError(where, f"no landmark of the tracks could be used ({reasons or 'none reached the update'}): the run "
                           "would be IMU-only; nothing was written (--imu-only runs without the camera)")
