"""Voxel IoU: the overlap of two occupancy grids, the one measure every stage reports
(reconstruction, detailing, held-out levels)."""

from __future__ import annotations

import numpy as np


def voxel_iou(a: np.ndarray, b: np.ndarray) -> float:
    """|a & b| / |a | b| of two bool grids of one shape; 1 when both are empty."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"grids of different shapes {a.shape} and {b.shape}")
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0
