"""Oriented 3D boxes (ground truth of the real data sets)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from caal.geometry import transform_points


@dataclass
class Box3D:
    """An oriented box.

    Attributes
    ----------
    center_m : (3,) box centre in the frame the box is expressed in
    size_m : (3,) full extents along the box axes (the columns of ``rotation``)
    rotation : (3, 3) box axes -> frame
    label : class name
    """

    center_m: np.ndarray
    size_m: np.ndarray
    rotation: np.ndarray
    label: str

    def contains(self, points_m: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """Boolean (N,) for points (N, 3) inside the box grown by ``margin_m`` on every side."""
        local = (np.asarray(points_m, dtype=float).reshape(-1, 3) - self.center_m) @ self.rotation
        return np.all(np.abs(local) <= self.size_m / 2 + margin_m, axis=1)

    def corners(self) -> np.ndarray:
        """The 8 corners (8, 3)."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        return self.center_m + (signs * self.size_m / 2) @ self.rotation.T

    def transformed(self, T_b_a: np.ndarray) -> "Box3D":
        """The same box expressed in frame b."""
        return Box3D(transform_points(T_b_a, self.center_m[None])[0], self.size_m.copy(), T_b_a[:3, :3] @ self.rotation, self.label)
