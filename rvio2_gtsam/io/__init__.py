"""Data I/O: the EuRoC layout with the tracks extension, sensor YAML, Kalibr and TUM files (CONVENTIONS §2–§4)."""
from .csv_io import ns_to_seconds, read_table, seconds_to_ns  # noqa: F401
from .euroc import (  # noqa: F401
    as_dataset,
    check_model,
    read_camera_sensor,
    read_dataset,
    read_groundtruth,
    read_image_stamps,
    read_imu,
    read_imu_sensor,
    read_T_BS,
    read_tracks,
    write_camera_sensor,
    write_dataset,
    write_groundtruth,
    write_image_stamps,
    write_imu,
    write_imu_sensor,
    write_tracks,
)
from .kalibr import read_kalibr, read_kalibr_camera, read_kalibr_imu, write_kalibr_camchain, write_kalibr_imu  # noqa: F401
from .tum import read_tum, write_tum  # noqa: F401
from .yaml_io import load_yaml  # noqa: F401

__all__ = [
    "load_yaml", "read_table", "seconds_to_ns", "ns_to_seconds",
    "read_imu", "read_imu_sensor", "read_camera_sensor", "read_T_BS", "read_image_stamps", "read_tracks",
    "read_groundtruth", "read_dataset",
    "write_imu", "write_imu_sensor", "write_camera_sensor", "write_image_stamps", "write_tracks",
    "write_groundtruth", "write_dataset",
    "read_kalibr", "read_kalibr_camera", "read_kalibr_imu", "write_kalibr_camchain", "write_kalibr_imu",
    "read_tum", "write_tum",
]
