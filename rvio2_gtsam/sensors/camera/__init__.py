"""The camera as a sensor plugin: its landmarks in the filter (filter_part.py) and in the oracle
(smoother_part.py). Its data (cam0) are read and written by rvio2_gtsam/io/euroc.py (CONVENTIONS §4:
the camera's layout is the contract's core), its steps are the images, its effects CONVENTIONS §5's."""
from __future__ import annotations

from factors.camera_term import CAMERA_EFFECTS

from ..base import Sensor

# The χ² gate of each landmark's projected innovation, the probability of its χ²(dof) quantile (R-VIO2's
# implementation): the filters reject a landmark beyond it (filter_part.py); the oracle's robust loss
# starts there and drops what lies beyond it (smoother_part.py), so that the two estimators use the same
# landmarks. Defined once, here.
GATE_PROBABILITY = 0.95


class Camera(Sensor):
    name = "camera"
    folder = "cam0"
    effects = CAMERA_EFFECTS

    def filter_part(self, filt):
        from .filter_part import CameraFilterPart

        return CameraFilterPart(filt)

    def smoother_part(self, oracle):
        from .smoother_part import CameraSmootherPart

        return CameraSmootherPart(oracle)

    def motion_start(self, dataset, calib, model, chain):
        from .motion_start import camera_motion_start

        return camera_motion_start(dataset, calib, model, chain)


CAMERA = Camera()
