"""A textured room for the image renderer: the box of ``scene.room_landmarks`` (walls, floor and
ceiling around the path) plus a few pillars standing between the path and the walls (parallax and
occlusion), every face covered by a procedural texture with corners at several scales.

The texture is a sum of square blocks of hashed grey values at ``TEXTURE_SCALES_M`` (one lattice per
scale, shifted per face), so every face point has one deterministic intensity: a corner of a block
is a corner in the image at any distance where the block spans a few pixels, which is what a corner
detector (Shi-Tomasi) and KLT lock onto in a real room (posters, shelves, tiles)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import room_box

TEXTURE_SCALES_M = (0.9, 0.33, 0.12)  # block edge lengths of the texture lattices [m]
TEXTURE_WEIGHTS = (0.45, 0.35, 0.20)  # contrast of each scale (sum 1)
PILLARS = 6  # vertical pillars between the path and the walls
PILLAR_SIZE_M = (0.35, 0.7)  # range of a pillar's edge length [m]
PILLAR_CLEARANCE_M = 1.0  # pillars keep this distance from the path's bounding box
FACE_SHADE = 0.25  # weight of a per-face brightness (walls, floor and pillars differ in tone)
NO_HIT = np.inf


@dataclass
class TexturedRoom:
    """Axis-aligned boxes in G: the room (seen from inside) and pillars (seen from outside)."""

    lo: np.ndarray  # (3,) room corner [m]
    hi: np.ndarray  # (3,)
    pillars_lo: np.ndarray  # (P,3)
    pillars_hi: np.ndarray  # (P,3)
    seed: int

    def intersect(self, origin: np.ndarray, direction: np.ndarray,
                  pillars: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Distance along each ray to the first surface (N,) and the face hit (N,) for rays
        ``origin + s · direction`` (origin (N,3) or (3,), direction (N,3)) that start inside the room;
        faces are numbered ``6·box + 2·axis + side`` with box 0 the room."""
        o = np.broadcast_to(np.asarray(origin, dtype=direction.dtype), direction.shape)
        ox, oy, oz = o[:, 0], o[:, 1], o[:, 2]
        dx, dy, dz = direction[:, 0], direction[:, 1], direction[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            ix, iy, iz = 1.0 / dx, 1.0 / dy, 1.0 / dz
            # room, from inside: the nearest exit face (one slab per axis)
            depth = np.full(len(dx), NO_HIT, dtype=direction.dtype)
            face = np.full(len(dx), -1, dtype=np.int64)
            for axis, (oa, ia, da) in enumerate(((ox, ix, dx), (oy, iy, dy), (oz, iz, dz))):
                hi, lo = float(self.hi[axis]), float(self.lo[axis])  # Python floats keep float32 rays float32
                s_exit = np.where(da > 0, (hi - oa) * ia, (lo - oa) * ia)
                nearer = (s_exit > 0) & (s_exit < depth)
                depth = np.where(nearer, s_exit, depth)
                face = np.where(nearer, 2 * axis + (da > 0), face)
        if pillars:
            for b, (plo, phi) in enumerate(zip(self.pillars_lo, self.pillars_hi), start=1):
                depth, face = self._pillar(b, plo, phi, o, direction, depth, face)
        return depth, face

    def intersect_rows(self, origin: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`intersect` for an image: rays (R, C, 3) in R rows sharing one origin per row (R, 3).
        The same result, faster: a pillar's slab test runs only on the rays whose azimuth lies within
        the pillar's azimuth interval seen from their row's origin (a conservative cull)."""
        R, C, _ = direction.shape
        d = direction.reshape(-1, 3)
        o = np.repeat(origin, C, axis=0)
        depth, face = self.intersect(o, d, pillars=False)
        azimuth = np.arctan2(d[:, 1], d[:, 0])
        row = np.repeat(np.arange(R), C)
        for b, (plo, phi) in enumerate(zip(self.pillars_lo, self.pillars_hi), start=1):
            corners = np.array([[plo[0], plo[1]], [plo[0], phi[1]], [phi[0], plo[1]], [phi[0], phi[1]]])
            rel = corners[None, :, :] - origin[:, None, :2]  # (R,4,2)
            centre = np.arctan2(rel[..., 1].mean(axis=1), rel[..., 0].mean(axis=1))  # (R,)
            ang = _wrap(np.arctan2(rel[..., 1], rel[..., 0]) - centre[:, None])
            half = np.abs(ang).max(axis=1) + 1e-3  # (R,) rad, with a margin for round-off
            diff = _wrap(azimuth - centre.astype(azimuth.dtype)[row])
            idx = np.flatnonzero(np.abs(diff) <= half[row])
            if idx.size == 0:
                continue
            sub_depth, sub_face = self._pillar(b, plo, phi, o[idx], d[idx], depth[idx], face[idx])
            depth[idx], face[idx] = sub_depth, sub_face
        return depth, face

    def _pillar(self, b, plo, phi, o, d, depth, face):
        """Ray (N) against pillar ``b`` (floor to ceiling, so a 2-D slab test in x, y), from outside:
        its entry point where it is nearer than ``depth``."""
        ox, oy = o[:, 0], o[:, 1]
        dx, dy = d[:, 0], d[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            ix, iy = 1.0 / dx, 1.0 / dy
            ax, cx = (float(plo[0]) - ox) * ix, (float(phi[0]) - ox) * ix
            ay, cy = (float(plo[1]) - oy) * iy, (float(phi[1]) - oy) * iy
            near_x, near_y = np.fmin(ax, cx), np.fmin(ay, cy)
            far = np.fmin(np.fmax(ax, cx), np.fmax(ay, cy))
            enter_y = near_y > near_x
            s_in = np.where(enter_y, near_y, near_x)
            hit = (s_in <= far) & (s_in > 0) & (s_in < depth)
        side = np.where(enter_y, dy < 0, dx < 0)
        return np.where(hit, s_in, depth), np.where(hit, 6 * b + 2 * enter_y + side, face)

    def texture(self, points: np.ndarray, face: np.ndarray) -> np.ndarray:
        """Intensity in [0, 1] of surface points (N,3) on faces (N,): the multi-scale block texture."""
        axis = (face % 6) // 2
        # the two in-face coordinates: the axes other than the face normal
        u_axis = np.where(axis == 0, 1, 0)
        v_axis = np.where(axis == 2, 1, 2)
        rows = np.arange(points.shape[0])
        u, v = points[rows, u_axis], points[rows, v_axis]
        value = np.zeros(points.shape[0])
        face64 = face.astype(np.int64)
        for k, (scale, weight) in enumerate(zip(TEXTURE_SCALES_M, TEXTURE_WEIGHTS)):
            iu = np.floor(u * (1.0 / scale)).astype(np.int64)
            iv = np.floor(v * (1.0 / scale)).astype(np.int64)
            value += weight * _hash01(iu, iv, face64 * 7 + k, self.seed)
        faces = np.arange(6 * (len(self.pillars_lo) + 1), dtype=np.int64)
        shade = _hash01(faces, faces, np.full_like(faces, 99), self.seed)  # one tone per face
        return (1.0 - FACE_SHADE) * value + FACE_SHADE * shade[face64]


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [−π, π)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _hash01(i: np.ndarray, j: np.ndarray, k: np.ndarray, seed: int) -> np.ndarray:
    """A deterministic pseudo-random value in [0, 1) per int64 triple (splitmix64-style mixing)."""
    with np.errstate(over="ignore"):
        h = (i.view(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
             ^ j.view(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
             ^ k.view(np.uint64) * np.uint64(0x165667B19E3779F9)
             ^ np.uint64(seed & 0xFFFFFFFF) * np.uint64(0x27D4EB2F165667C5))
        h ^= h >> np.uint64(31)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(29)
        h *= np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(32)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def textured_room(positions: np.ndarray, rng: np.random.Generator) -> TexturedRoom:
    """The room around ``positions`` (N,3) of the path (the same box as ``scene.room_landmarks``),
    with ``PILLARS`` pillars from floor to ceiling placed at random in the band between the path and
    the walls."""
    lo, hi = room_box(positions)
    path_lo = positions.min(axis=0) - PILLAR_CLEARANCE_M
    path_hi = positions.max(axis=0) + PILLAR_CLEARANCE_M
    p_lo, p_hi = [], []
    while len(p_lo) < PILLARS:
        size = rng.uniform(*PILLAR_SIZE_M, size=2)
        centre = rng.uniform(lo[:2] + 0.5, hi[:2] - 0.5)
        a, b = centre - size / 2, centre + size / 2
        if np.all(b > path_lo[:2]) and np.all(a < path_hi[:2]):
            continue  # overlaps the path's footprint
        p_lo.append([a[0], a[1], lo[2]])
        p_hi.append([b[0], b[1], hi[2]])
    return TexturedRoom(lo, hi, np.array(p_lo), np.array(p_hi), int(rng.integers(1 << 31)))
