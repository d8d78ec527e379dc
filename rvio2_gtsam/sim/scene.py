"""A room of landmarks around the path: the six faces of a box that encloses the trajectory
with a margin, each face carrying points at several depths (the wall itself and layers in
front of it, like shelves and pillars), so that every view has parallax."""
from __future__ import annotations

import numpy as np

WALL_MARGIN_M = 3.0  # distance from the trajectory's bounding box to the walls
MIN_HALF_HEIGHT_M = 1.5  # floor and ceiling at least this far from the path (vertical)
LAYER_DEPTHS_M = (0.0, 0.6, 1.4)  # depth layers in front of each wall
DENSITY_PER_M2 = 6.0  # landmarks per m² of wall, per layer


def room_box(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The room's corners ``lo, hi`` (3,) around the path ``positions`` (N,3): walls ``WALL_MARGIN_M``
    beyond it, floor and ceiling at least ``MIN_HALF_HEIGHT_M`` from it."""
    lo = positions.min(axis=0) - WALL_MARGIN_M
    hi = positions.max(axis=0) + WALL_MARGIN_M
    centre_z = 0.5 * (lo[2] + hi[2])
    half_z = max(0.5 * (hi[2] - lo[2]) - WALL_MARGIN_M + MIN_HALF_HEIGHT_M, MIN_HALF_HEIGHT_M)
    lo[2], hi[2] = centre_z - half_z, centre_z + half_z
    return lo, hi


def room_landmarks(positions: np.ndarray, rng: np.random.Generator,
                   density: float = DENSITY_PER_M2) -> np.ndarray:
    """Landmarks ``p_G_L`` (M,3) on the faces of a box around ``positions`` (N,3), in layers."""
    lo, hi = room_box(positions)
    points = []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        area = np.prod(hi[others] - lo[others])
        for side, inward in ((lo[axis], +1.0), (hi[axis], -1.0)):
            for depth in LAYER_DEPTHS_M:
                n = rng.poisson(density * area)
                p = np.empty((n, 3))
                p[:, others] = rng.uniform(lo[others], hi[others], size=(n, 2))
                p[:, axis] = side + inward * (depth + rng.uniform(0.0, 0.2, size=n))
                points.append(p)
    return np.concatenate(points)
