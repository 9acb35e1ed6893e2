"""Metrics: MRE/RMSE (paper Eqs. 13-14); labeling metrics follow in issue 3."""

from __future__ import annotations

import numpy as np


def mean_reprojection_error(residuals_px: np.ndarray) -> float:
    """Eq. 13: mean Euclidean length of residuals (K, 2), px."""
    residuals_px = np.asarray(residuals_px, dtype=float).reshape(-1, 2)
    return float(np.mean(np.linalg.norm(residuals_px, axis=1))) if len(residuals_px) else float("nan")


def rms_reprojection_error(residuals_px: np.ndarray) -> float:
    """Eq. 14: root of the mean squared Euclidean residual (K, 2), px."""
    residuals_px = np.asarray(residuals_px, dtype=float).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(residuals_px**2, axis=1)))) if len(residuals_px) else float("nan")
