"""rvio2-gtsam: square-root robocentric VIO (R-VIO2) on GTSAM."""
from factors import _threads  # noqa: F401  (one BLAS thread, before numpy loads)
__version__ = "0.1.0"
