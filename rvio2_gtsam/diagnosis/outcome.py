"""The outcome of a diagnosis: the ``Diagnosis`` record (the fits, the tests, the verdict's after fit,
the drift tests) and what it reads of the data set (its summary, truth.json next to it)."""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import timebase
from ..estimator.model import Model
from .effect_tests import Candidates
from .recording import FitRecord





ESTIMATOR = "square-root filter (R-VIO2, rvio2 run --estimator filter), recording innovations and residuals"


@dataclass
class Diagnosis:
    dataset_root: str
    candidates: Candidates
    after_name: str | None  # the verdict's effect (first recommended finding no other absorbs), added in the "after" fit
    truth: dict | None  # effect name -> true value (truth.json), if known
    ate_base: float | None
    ate_after: float | None
    data: dict = field(default_factory=dict)  # data_summary(dataset): span, images, IMU samples, ...
    run: dict = field(default_factory=dict)  # estimator settings of the fits (window, init, options)
    drift: list = field(default_factory=list)  # [drift.DriftTest]: constant or drifting, per held / added effect
    after_fit: FitRecord | None = None  # the after when the verdict's effect drifts (its drifting fit), else its refit
    after_location: object = None  # misfit_location.MisfitLocation of after_fit
    shape: dict | None = None  # shape.missing_shape of the first unexplained (else the first) location

    @property
    def model(self) -> Model:
        return self.candidates.model

    @property
    def base(self) -> FitRecord:
        return self.candidates.base

    @property
    def after(self) -> FitRecord | None:
        if self.after_name is None:
            return None
        return self.after_fit if self.after_fit is not None else self.candidates.refits[self.after_name]

    @property
    def first(self):
        return self.candidates.tests[0] if self.candidates.tests else None


def read_truth(dataset_root) -> dict | None:
    """``{effect: value}`` from ``DATASET/truth.json`` (the simulator's), or None."""
    p = Path(dataset_root) / "truth.json"
    if not p.is_file():
        return None
    try:
        t = json.loads(p.read_text())
        return {k: np.asarray(v["value"], dtype=float) for k, v in t["effects"].items()}
    except (ValueError, KeyError, TypeError):
        return None


def read_variations(dataset_root, shift_s: float = 0.0) -> dict | None:
    """truth.json's ``variations`` (the true values of drifting effects over time, in seconds since the
    first IMU sample), or None; ``shift_s`` is subtracted from their times (to the report's axis,
    timebase: the first image is ``shift_s`` after the first IMU sample)."""
    p = Path(dataset_root) / "truth.json"
    try:
        var = json.loads(p.read_text()).get("variations") if p.is_file() else None
    except (ValueError, AttributeError):
        return None
    if not isinstance(var, dict):
        return None
    return {k: {**v, "t_s": (np.asarray(v["t_s"], dtype=float) - shift_s).tolist()} for k, v in var.items()
            if isinstance(v, dict) and "t_s" in v}


def final_path(root) -> str:
    """``root`` with a temporary output folder (``.NAME.partial-XXXX``) replaced by the folder it becomes."""
    return str(Path(*[re.sub(r"^\.(.+)\.partial-.*$", r"\1", part) for part in Path(str(root)).parts]))


def dataset_name(root) -> str:
    """The data set's name for a reader: its folder, with the temporary folder an output is built in
    (``.NAME.partial-XXXX``, outputs.atomic_output_dir, e.g. ``rvio2 demo``'s data set) replaced by
    the folder it becomes (``NAME``); prefixed by its parent when the folder's own name says little
    (``dataset``, ``data``, ``mav0``) or the parent was such a temporary folder."""
    parts, partial = [], False
    for part in Path(str(root)).parts:
        m = re.match(r"^\.(.+)\.partial-", part)
        partial |= m is not None
        parts.append(m.group(1) if m else part)
    parts = [x for x in parts if x not in ("/", "", ".")]
    if not parts:
        return str(root)
    name = parts[-1]
    if len(parts) > 1 and (name in ("dataset", "data", "mav0") or partial):
        name = f"{parts[-2]}/{name}"
    return name


def data_summary(dataset) -> dict:
    """What the data set holds: name, root, span of the IMU [s], images, IMU samples, track
    observations, each plugin sensor's measurements (``measurements``), ground truth, and the simulation (truth.json)."""
    out = {"name": dataset_name(dataset.root), "root": final_path(dataset.root)}
    t = np.asarray(dataset.imu.t_ns, dtype=np.int64)
    out["span_s"] = float((t[-1] - t[0]) * 1e-9) if len(t) > 1 else 0.0
    out["imu_samples"] = int(len(t))
    out["images"] = int(len(dataset.images.t_ns)) if dataset.images is not None else 0
    out["track_observations"] = int(len(dataset.tracks.t_ns)) if dataset.tracks is not None else 0
    out["tracks"] = int(len(np.unique(dataset.tracks.feature_id))) if dataset.tracks is not None else 0
    out["measurements"] = {name: int(len(rec.measurements)) for name, rec in dataset.aiding.items()}  # per plugin sensor
    out["groundtruth"] = dataset.groundtruth is not None
    origin_ns, what = timebase.origin(dataset)
    out["time_origin"] = {"what": what, "t_ns": origin_ns,  # every time [s] of diagnosis.json and the figures
                          "after_first_imu_s": (origin_ns - int(t[0])) * 1e-9 if len(t) else 0.0}
    try:  # the measurements inside the IMU's span (summary.json's data_use before a run)
        from ..estimator.coverage import before_run

        out["data_use"] = before_run(dataset, strict=False)
    except (AttributeError, TypeError):  # a data set built by hand without stamps
        pass
    tj = Path(str(dataset.root)) / "truth.json"
    if tj.is_file():
        try:
            t = json.loads(tj.read_text())
            out["simulated"] = {k: t[k] for k in ("trajectory", "duration_s", "seed", "hidden_effects", "generator") if k in t}
        except (ValueError, TypeError):
            pass
    return out
