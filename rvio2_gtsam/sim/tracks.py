"""A KLT-like tracker on simulated observations: tracks end at random (geometric lengths) or
when their landmark leaves the image; new tracks start in the emptiest image cells to keep
``target`` features; feature ids are never reused (a landmark seen again gets a new id)."""
from __future__ import annotations

import numpy as np

GRID = (8, 6)  # image cells for spreading new features


class KltLikeTracker:
    """Decides which landmark observations form which tracks, image by image."""

    def __init__(self, width: int, height: int, target: int, mean_length: float,
                 rng: np.random.Generator):
        self.width, self.height = width, height
        self.target, self.rng = target, rng
        self.p_end = 1.0 / max(mean_length, 1.0)
        self.active: dict[int, int] = {}  # landmark -> feature id
        self.next_id = 0

    def _cells(self, uv: np.ndarray) -> np.ndarray:
        cu = np.clip((uv[:, 0] / self.width * GRID[0]).astype(int), 0, GRID[0] - 1)
        cv = np.clip((uv[:, 1] / self.height * GRID[1]).astype(int), 0, GRID[1] - 1)
        return cv * GRID[0] + cu

    def step(self, landmarks: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Feature ids and landmark indices tracked in this image, given the visible ones."""
        visible = {int(l): i for i, l in enumerate(landmarks)}
        survivors = {l: f for l, f in self.active.items()
                     if l in visible and self.rng.random() >= self.p_end}
        need = self.target - len(survivors)
        if need > 0:
            free = np.array([i for l, i in visible.items() if l not in survivors], dtype=int)
            if free.size:
                cells = self._cells(uv[free])
                occupancy = np.bincount(self._cells(uv[[visible[l] for l in survivors]]) if survivors
                                        else np.zeros(0, dtype=int), minlength=GRID[0] * GRID[1])
                order = self.rng.permutation(free.size)
                # emptiest cells first, random within a cell; a running count spreads the picks
                rank = np.zeros(free.size)
                seen = occupancy.astype(float).copy()
                for j in order:
                    rank[j] = seen[cells[j]]
                    seen[cells[j]] += 1
                position = np.empty(free.size)
                position[order] = np.arange(free.size)
                for j in np.lexsort((position, rank))[:need]:
                    survivors[int(landmarks[free[j]])] = self.next_id
                    self.next_id += 1
        self.active = survivors
        lm = np.fromiter(survivors.keys(), dtype=int, count=len(survivors))
        fid = np.fromiter(survivors.values(), dtype=np.int64, count=len(survivors))
        order = np.argsort(fid)
        return fid[order], lm[order]
