"""GTSAM keys of the robocentric variables of image step k (docs/conventions.md)."""
from __future__ import annotations

import gtsam

from factors.effects import EFFECT_NAMES


def R_rel(k): return gtsam.symbol("r", k)  # orientation of R_k in R_{k-1}
def p_rel(k): return gtsam.symbol("q", k)  # position of R_k in R_{k-1}
def v(k): return gtsam.symbol("v", k)  # velocity of I_k in I_k
def b_g(k): return gtsam.symbol("w", k)
def b_a(k): return gtsam.symbol("a", k)
def R_G(k): return gtsam.symbol("o", k)  # orientation of R_k in G
def p_G(k): return gtsam.symbol("x", k)  # position of G in R_k
def g(k): return gtsam.symbol("g", k)  # gravity in R_k
def lam(j): return gtsam.symbol("l", j)  # inverse-depth landmark
def effect(name): return gtsam.symbol("e", EFFECT_NAMES.index(name))  # an effect's parameter block
def effect_at(name, k): return gtsam.symbol("d", (EFFECT_NAMES.index(name) << 32) + k)  # a drifting effect at step k
def effect_rate(name): return gtsam.symbol("z", EFFECT_NAMES.index(name))  # a linearly drifting effect's rate


def sensor_blocks() -> list[tuple[str, str, int]]:
    """``[(sensor, block, dim)]`` of every registered aiding sensor's own blocks, in registry order."""
    from ..sensors import AIDING_SENSORS

    return [(s.name, b, d) for s in AIDING_SENSORS for b, d, _ in s.blocks]


def sensor_block(sensor: str, block: str):
    """A sensor's own block (e.g. the position sensor's frame T_WG: ``y0``)."""
    names = [(s, b) for s, b, _ in sensor_blocks()]
    return gtsam.symbol("y", names.index((sensor, block)))
