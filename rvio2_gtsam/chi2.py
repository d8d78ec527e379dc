"""χ² quantiles of the filter's gates, from ``scipy.special``: the functions ``scipy.stats.chi2``
itself calls (``chi2_gen._ppf``: ``2 gammaincinv(k/2, q)``), without importing ``scipy.stats``,
which costs about 1.2 s a process (``scipy.special`` 0.3 s). Every worker process of the diagnosis
runs the filter, whose gates need these and nothing else of ``scipy.stats``; the statistics of the
diagnosis itself use ``scipy.stats``. tests/test_filters.py checks both agree."""
from __future__ import annotations

import numpy as np
from scipy.special import gammaincinv


def ppf(q: float, dof):
    """The χ²(``dof``) quantile ``q`` (0 < q < 1), as ``scipy.stats.chi2.ppf(q, dof)``."""
    if not 0.0 < q < 1.0:
        raise ValueError(f"χ² quantile {q}: must be in (0, 1)")
    return 2.0 * gammaincinv(0.5 * np.asarray(dof, dtype=float), q)
