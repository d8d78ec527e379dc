"""numba, when it is there and not switched off (``RVIO2_NO_KERNEL=1``): the compiled kernels
(factors/triangulation_kernel.py, factors/nullspace_kernel.py, factors/imu_kernel.py) and their numpy
fallbacks (a compiled kernel only where numpy cannot get there, with the fallback tested)."""
from __future__ import annotations

import os

try:  # a dependency (pyproject.toml), but the numpy fallbacks run where it cannot be imported
    if os.environ.get("RVIO2_NO_KERNEL"):
        raise ImportError("RVIO2_NO_KERNEL is set")
    import numba
except ImportError:  # pragma: no cover - the fallback is tested by setting RVIO2_NO_KERNEL
    numba = None


def available() -> bool:
    """Whether the compiled kernels can be used (numba importable)."""
    return numba is not None


def jit(f):
    """Compiled (numba, cached on disk next to the source) when numba is there, else ``f`` itself.
    Division by zero gives inf/nan as in numpy (``error_model="numpy"``), not Python's exception:
    the kernels test for finite values where numpy's code does."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(f) if numba is not None else f
