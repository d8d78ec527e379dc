"""The filter state (R-VIO2 eq. 8–10) as an ordered list of keyed blocks, shared by the
square-root filter and the covariance EKF: the global state ``(θ_G, p_G, g)``, the calibration
blocks of the effects the model holds, the window of relative poses ``(R_rel, p_rel)`` per image,
and the velocity and biases of the newest image (two sets while an update is in progress).

Keys are tuples: ``("theta_G",)``, ``("p_G",)``, ``("g",)``, ``("effect", name)``,
``("R_rel", k)``, ``("p_rel", k)``, ``("v", k)``, ``("b_g", k)``, ``("b_a", k)`` with ``k`` the
image index. Rotations are 3×3 matrices with right perturbations; everything else is a vector
(docs/conventions.md). The error-state column of a block follows the list order."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from factors import so3

ROT_KEYS = ("theta_G", "R_rel")


def is_rotation(key: tuple) -> bool:
    return key[0] in ROT_KEYS


@dataclass
class FilterState:
    """Values and column layout of the error state."""

    keys: list[tuple] = field(default_factory=list)
    values: dict[tuple, np.ndarray] = field(default_factory=dict)
    _layout: tuple | None = field(default=None, repr=False, compare=False)  # (keys, slices, dim), see slices()

    def dim_of(self, key) -> int:
        return 3 if is_rotation(key) else int(np.asarray(self.values[key]).size)

    @property
    def dim(self) -> int:
        return self._columns()[2]

    def slices(self) -> dict[tuple, slice]:
        return dict(self._columns()[1])

    def _columns(self):
        """The column layout, computed once per list of keys (add/remove change it)."""
        if self._layout is None or self._layout[0] != self.keys:
            out, c = {}, 0
            for k in self.keys:
                d = self.dim_of(k)
                out[k] = slice(c, c + d)
                c += d
            self._layout = (list(self.keys), out, c)
        return self._layout

    def columns(self, keys) -> np.ndarray:
        """Column indices of ``keys`` (in that order)."""
        sl = self._columns()[1]
        return np.concatenate([np.arange(sl[k].start, sl[k].stop) for k in keys])

    def add(self, key, value) -> None:
        """Append a block at the end of the error state."""
        assert key not in self.values, key
        self.keys.append(key)
        self.values[key] = np.array(value, dtype=float)

    def remove(self, keys) -> None:
        for k in keys:
            self.keys.remove(k)
            del self.values[k]

    def retract(self, delta: np.ndarray) -> "FilterState":
        """``x ⊞ δx``: right perturbation on rotations, addition elsewhere (R-VIO2 eq. 41)."""
        out = FilterState(list(self.keys), {}, self._layout)
        rot = []
        for k, s in self._columns()[1].items():
            if is_rotation(k):
                rot.append((k, s.start))
            else:
                out.values[k] = self.values[k] + delta[s]
        if rot:  # every rotation block's Exp in one call
            E = so3.exp(delta[np.array([st for _, st in rot])[:, None] + np.arange(3)])
            for (k, _), Ek in zip(rot, E):
                out.values[k] = self.values[k] @ Ek
        out.values = {k: out.values[k] for k in self.keys}  # the layout's order
        return out

    def local(self, other: "FilterState") -> np.ndarray:
        """``other ⊟ self`` over this layout (``self.retract(local) == other``)."""
        parts = []
        for k in self.keys:
            a, b = self.values[k], other.values[k]
            parts.append(so3.log(a.T @ b) if is_rotation(k) else b - a)
        return np.concatenate(parts) if parts else np.zeros(0)

    def copy(self) -> "FilterState":
        return FilterState(list(self.keys), {k: np.array(v) for k, v in self.values.items()}, self._layout)

    def scatter(self, n_rows: int, blocks: dict[tuple, np.ndarray]) -> np.ndarray:
        """A dense Jacobian (n_rows × dim) from per-key blocks; keys not given are zero."""
        J = np.zeros((n_rows, self.dim))
        sl = self._columns()[1]
        for k, Jk in blocks.items():
            J[:, sl[k]] += Jk
        return J

    # --- named views -------------------------------------------------------------------------
    def window_frames(self) -> list[int]:
        """Image indices of the window: the anchor frame (no R_rel of its own) and every k with R_rel."""
        ks = [k[1] for k in self.keys if k[0] == "R_rel"]
        return ([ks[0] - 1] + ks) if ks else [self.newest]

    @property
    def newest(self) -> int:
        return max(k[1] for k in self.keys if k[0] == "v")
