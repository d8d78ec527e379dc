"""The information-form oracle: a GTSAM fixed-lag smoother over the robocentric variables."""
from .oracle import OracleSmoother, run_smoother  # noqa: F401
