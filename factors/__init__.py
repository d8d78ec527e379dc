"""The physics layer of rvio2-gtsam: calibration, physical effects, sensor models and the
R-VIO2 cost terms with analytic Jacobians. Depends on gtsam and numpy only."""
from . import _threads  # noqa: F401  (one BLAS thread, before numpy loads)

from .calibration import Calibration, CameraIntrinsics  # noqa: F401
from .effects import EFFECT_NAMES, EFFECTS, Effect, EffectError, UnknownEffect, apply_effects, get_effect  # noqa: F401
