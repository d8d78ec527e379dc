"""Independent baselines built only from GTSAM's own factors (to check the robocentric oracle)."""
from rvio2_gtsam.baseline.worldcentric import BaselineResult, run_worldcentric

__all__ = ["BaselineResult", "run_worldcentric"]
