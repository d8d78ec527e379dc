"""Independent baselines built only from GTSAM's own factors (to check the robocentric oracle)."""
from rvio2_gtsam.baseline.worldcentric import BaselineResult, run_worldcentric
from rvio2_gtsam.baseline.eqvio import EqvioResult, position_ate, run_eqvio  # noqa: F401

__all__ = ["BaselineResult", "run_worldcentric"]
