"""rvio2-gtsam: square-root robocentric VIO (R-VIO2) on GTSAM."""
__version__ = "0.1.0"
