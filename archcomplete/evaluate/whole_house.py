"""The whole-house test a user would make of stage 2: a house's 64^3 grid detailed to 512^3,
held against the same house voxelised directly at 512^3, beside plain subdivision of the 64^3
grid (the trivial baseline).

Three measures, each on the fine grid:

* voxel IoU;
* surface F-score at tau fine voxels: surface voxels (mass with a void face neighbour) of one
  grid within tau of the other's, precision and recall combined (the detail a viewer sees);
* the isolated fraction: mass voxels with no mass among their 26 neighbours (speckle).

Distances are computed on the two grids' joint bounding box only (a house fills a few per cent
of the cube), with SciPy's exact Euclidean distance transform.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from archcomplete.voxels.iou import voxel_iou


def _joint_crop(a: np.ndarray, b: np.ndarray, pad: int) -> tuple[np.ndarray, np.ndarray]:
    both = a | b
    if not both.any():
        return a[:0, :0, :0], b[:0, :0, :0]
    idx = [np.nonzero(both.any(axis=tuple(x for x in range(3) if x != ax)))[0] for ax in range(3)]
    sl = tuple(slice(max(0, int(i[0]) - pad), int(i[-1]) + 1 + pad) for i in idx)
    return a[sl], b[sl]


def surface(occ: np.ndarray) -> np.ndarray:
    """Mass voxels with at least one void face neighbour (outside the grid counts as void)."""
    inner = ndimage.binary_erosion(occ, structure=ndimage.generate_binary_structure(3, 1), border_value=0)
    return occ & ~inner


def surface_fscore(pred: np.ndarray, truth: np.ndarray, tau: float = 2.0) -> dict:
    """Precision, recall and F-score of the surfaces at distance ``tau`` (voxels)."""
    p, t = _joint_crop(np.asarray(pred, bool), np.asarray(truth, bool), pad=int(np.ceil(tau)) + 1)
    sp, st = surface(p), surface(t)
    if not sp.any() or not st.any():
        return {"precision": 0.0, "recall": 0.0, "fscore": 0.0}
    to_truth = ndimage.distance_transform_edt(~st)
    to_pred = ndimage.distance_transform_edt(~sp)
    precision = float((to_truth[sp] <= tau).mean())
    recall = float((to_pred[st] <= tau).mean())
    f = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "fscore": f}


def isolated_fraction(occ: np.ndarray) -> float:
    """The share of mass voxels with no mass among their 26 neighbours."""
    occ = np.asarray(occ, bool)
    if not occ.any():
        return 0.0
    crop, _ = _joint_crop(occ, occ, pad=1)
    neighbours = ndimage.convolve(crop.astype(np.uint8), np.ones((3, 3, 3), np.uint8), mode="constant") - crop
    return float((crop & (neighbours == 0)).sum() / crop.sum())


def compare(pred: np.ndarray, truth: np.ndarray, tau: float = 2.0) -> dict:
    """IoU, surface F-score at ``tau`` and isolated fraction of ``pred`` against ``truth``."""
    pred, truth = np.asarray(pred, bool), np.asarray(truth, bool)
    return {"iou": voxel_iou(pred, truth), **surface_fscore(pred, truth, tau), "isolated": isolated_fraction(pred),
            "mass": int(pred.sum()), "truth_mass": int(truth.sum())}
