"""Central numerical derivatives in the project's conventions (right perturbation for rotations)."""
from __future__ import annotations

import numpy as np

from factors import so3


def perturb(kind, x, eps):
    return np.asarray(x) @ so3.exp(eps) if kind == "rot" else np.asarray(x, float) + eps


def numerical_jacobian(f, args, kinds, index, h=1e-6):
    """d f(args) / d (local coordinates of args[index]); ``f`` returns a vector."""
    dim = 3 if kinds[index] == "rot" else np.asarray(args[index]).size
    cols = []
    for j in range(dim):
        e = np.zeros(dim)
        e[j] = h
        plus, minus = list(args), list(args)
        plus[index] = perturb(kinds[index], args[index], e)
        minus[index] = perturb(kinds[index], args[index], -e)
        cols.append((np.asarray(f(*plus)) - np.asarray(f(*minus))) / (2 * h))
    return np.stack(cols, axis=-1)


def relative_error(J_analytic, J_numeric, floor=1e-6):
    """max |J_a − J_n| / max(max |J_n|, floor)."""
    return float(np.max(np.abs(J_analytic - J_numeric)) / max(np.max(np.abs(J_numeric)), floor))


def random_rotation(rng, scale=1.0):
    return so3.exp(rng.normal(size=3) * scale)
