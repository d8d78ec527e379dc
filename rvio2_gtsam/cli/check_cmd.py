"""``rvio2 check DATASET [--calib CAMCHAIN [--imu-calib IMU_YAML]]``: load a data set as the
estimators will (CONVENTIONS §4) and print what it holds; exit 2 with ``FILE:LINE: problem``
on the first bad input."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import read_dataset, read_kalibr
from .help import HelpFormatter, plain


def add_parser(sub) -> None:
    p = sub.add_parser("check", help="load a data set and summarize it (or name its first problem)",
                       description=plain(__doc__), formatter_class=HelpFormatter)
    p.add_argument("dataset", type=Path, help="data set folder (EuRoC ASL layout + cam0/tracks.csv; docs/data_format.md)")
    p.add_argument("--calib", type=Path, help="Kalibr camchain-imucam.yaml replacing cam0/sensor.yaml")
    p.add_argument("--imu-calib", type=Path, help="Kalibr imu.yaml replacing imu0/sensor.yaml")


def _span(t_ns) -> str:
    if len(t_ns) < 2:
        return f"{len(t_ns)} stamps"
    dt = np.diff(t_ns) * 1e-9
    return f"{(t_ns[-1] - t_ns[0]) * 1e-9:.2f} s at {1.0 / np.median(dt):.1f} Hz"


def run(args) -> int:
    ds = read_dataset(args.dataset)
    if args.calib is not None:
        ds.camera_sensor, imu = read_kalibr(args.calib, args.imu_calib,
                                            rate_hz=ds.camera_sensor.rate_hz if ds.camera_sensor else 0.0)
        ds.imu_sensor = imu or ds.imu_sensor
    print(f"{ds.root}: imu0 {len(ds.imu)} samples, {_span(ds.imu.t_ns)}")
    if ds.camera_sensor is not None:
        c = ds.camera_sensor
        print(f"  cam0 {len(ds.images)} images, {_span(ds.images.t_ns)}, {c.resolution[0]}x{c.resolution[1]} "
              f"{c.distortion_model}, t_d={c.timeshift_cam_imu} s, t_r={c.readout_time} s, "
              + (f"σ={c.pixel_noise} px" if c.pixel_noise_declared else "σ not declared (measured by run/diagnose)"))
        if ds.tracks is not None:
            n_feat = len(np.unique(ds.tracks.feature_id))
            print(f"  tracks {len(ds.tracks)} observations of {n_feat} features")
        else:
            from ..errors import DataError
            from ..frontend import image_paths
            from ..io.euroc import mav0_folder

            try:
                paths = image_paths(ds, mav0_folder(args.dataset))
                print(f"  no cam0/tracks.csv: {len(paths)} image files under cam0/data/ "
                      "(run/diagnose track them with the front end, or: rvio2 track)")
            except DataError as err:
                raise DataError(mav0_folder(args.dataset) / "cam0" / "tracks.csv",
                                f"file not found, and no images to track ({err})") from None
    from ..sensors import get_sensor

    for name, rec in ds.aiding.items():  # the plugin sensors (rvio2_gtsam/sensors)
        sensor = get_sensor(name)
        noise = sensor.configured_noise(rec.config)
        print(f"  {sensor.folder} ({name}) {len(rec.measurements)} measurements, {_span(rec.measurements.t_ns)}, "
              + (f"σ={noise:g} {sensor.units}" if noise is not None else f"σ not declared (default {sensor.default_noise:g} {sensor.units})"))
    if ds.groundtruth is not None:
        print(f"  ground truth {len(ds.groundtruth)} poses, {_span(ds.groundtruth.t_ns)}")
    return 0
