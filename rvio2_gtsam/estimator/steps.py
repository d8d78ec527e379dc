"""The estimators' steps, and time ranges of a recording (docs/adding_a_sensor.md).

- **Steps**: the estimators step at the images (``Dataset.images``). A data set without a camera
  has no images: the steps are then the stamps of its first aiding sensor in the registry
  (rvio2_gtsam/sensors; the position sensor: one step per measurement, ~20 Hz on EuRoC's Leica).
  Each aiding measurement attaches to the step nearest its time (``AidingSensor.schedule``);
  factors.body_point integrates the IMU between the two either way.
- ``slice_dataset``: a time range of a recording (e.g. MH_01 from its rest period on).
"""
from __future__ import annotations

from ..errors import UsageError

from dataclasses import replace

import numpy as np

from ..types import Dataset, ImageStamps, ImuSamples, SensorRecording, Tracks


def _empty_tracks() -> Tracks:
    return Tracks(t_ns=np.zeros(0, np.int64), feature_id=np.zeros(0, np.int64), uv=np.zeros((0, 2)))


def with_steps(dataset: Dataset) -> Dataset:
    """The data set the estimators step through: unchanged with images; without a camera, one step
    per measurement of its first aiding sensor inside the IMU data (the "images" of the loop, no tracks)."""
    from ..sensors import AIDING_SENSORS, no_sensor_error

    if dataset.images is not None:
        if dataset.tracks is None:
            return replace(dataset, tracks=_empty_tracks())
        return dataset
    source = next((s for s in AIDING_SENSORS if s.name in dataset.sensors), None)
    if source is None:
        raise no_sensor_error(dataset.root)
    t = dataset.aiding[source.name].measurements.t_ns
    inside = (t > dataset.imu.t_ns[0]) & (t <= dataset.imu.t_ns[-1])
    steps = t[inside]
    return replace(dataset, images=ImageStamps(t_ns=steps.copy(), filenames=[]), tracks=_empty_tracks())


def slice_dataset(dataset: Dataset, start_s: float | None = None, end_s: float | None = None) -> Dataset:
    """The part of a recording from ``start_s`` to ``end_s`` seconds after its first IMU sample
    (IMU, images, tracks, every aiding sensor's measurements; the ground truth is kept whole)."""
    if start_s is None and end_s is None:
        return dataset
    t0 = int(dataset.imu.t_ns[0])
    lo = t0 + int(round((start_s or 0.0) * 1e9))
    hi = t0 + int(round(end_s * 1e9)) if end_s is not None else np.iinfo(np.int64).max
    if hi <= lo:
        raise UsageError(f"--end {end_s} must be after --start {start_s}")
    sel = lambda t: (t >= lo) & (t <= hi)  # noqa: E731
    imu = dataset.imu
    m = sel(imu.t_ns)
    if m.sum() < 2:
        span = (int(imu.t_ns[-1]) - t0) * 1e-9
        wanted = f"from {start_s or 0.0:g} s" + (f" to {end_s:g} s" if end_s is not None else " on")
        raise UsageError(f"{dataset.root}: no IMU data {wanted} (--start/--end count from the first IMU sample; "
                         f"the IMU runs 0 to {span:.1f} s)")
    out = replace(dataset, imu=ImuSamples(imu.t_ns[m], imu.gyro[m], imu.accel[m]))
    if dataset.images is not None:
        mi = sel(dataset.images.t_ns)
        names = [n for n, keep in zip(dataset.images.filenames, mi) if keep] if dataset.images.filenames else []
        out.images = ImageStamps(dataset.images.t_ns[mi], names)
    if dataset.tracks is not None:
        mt = sel(dataset.tracks.t_ns)
        out.tracks = Tracks(dataset.tracks.t_ns[mt], dataset.tracks.feature_id[mt], dataset.tracks.uv[mt])
    out.aiding = {name: SensorRecording(rec.config, rec.measurements.selected(sel(rec.measurements.t_ns)))
                  for name, rec in dataset.aiding.items()}
    return out
