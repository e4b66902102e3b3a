"""Shape novelty (paper §5.2, Figure 9; after HyperDiffusion and MeshGPT): for every
generated shape its five nearest training shapes by Chamfer distance, the distribution of
those distances as a histogram, and the closest pairs rendered side by side — a model
that only retrieves training houses shows a spike at zero."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from archcomplete.evaluate.metrics import pairwise_chamfer
from archcomplete.files import make_folder


def nearest_training(generated: list[np.ndarray], training: list[np.ndarray], k: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """(indices (G, k), CDs (G, k)) of each generated cloud's k nearest training clouds."""
    return nearest_in(pairwise_chamfer(generated, training), k)


def nearest_in(cd: np.ndarray, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """The same from a precomputed (generated x training) CD matrix."""
    k = min(k, cd.shape[1])
    idx = np.argsort(cd, axis=1)[:, :k]
    return idx, np.take_along_axis(cd, idx, axis=1)


def nearest_in_blocks(generated: list[np.ndarray], blocks, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """(ids (G, k), CDs (G, k)) of each generated cloud's k nearest training clouds, the
    training set given as blocks ``(ids, clouds)`` (so a whole training set is searched with
    one block's clouds in memory at a time); ids are the blocks' own (store rows)."""
    best_cd = np.full((len(generated), 0), np.inf)
    best_id = np.zeros((len(generated), 0), np.int64)
    for ids, clouds in blocks:
        if not len(clouds):
            continue
        cd = pairwise_chamfer(generated, clouds)
        best_cd = np.concatenate([best_cd, cd], axis=1)
        best_id = np.concatenate([best_id, np.broadcast_to(np.asarray(ids, np.int64), cd.shape)], axis=1)
        keep = np.argsort(best_cd, axis=1, kind="stable")[:, :k]
        best_cd = np.take_along_axis(best_cd, keep, axis=1)
        best_id = np.take_along_axis(best_id, keep, axis=1)
    if not best_cd.shape[1]:
        raise ValueError("the training set has no house to compare with")
    return best_id, best_cd


def plot_distribution(cds: np.ndarray, path: str | Path, title: str = "") -> Path:
    """Histogram of the nearest (and 2nd-5th nearest) training CDs of the generated shapes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.4), dpi=120)
    bins = np.linspace(0, max(float(cds.max()), 1e-6) * 1.05, 30)
    ax.hist(cds.reshape(-1), bins=bins, color="#9fb3d1", label=f"top-{cds.shape[1]} neighbours")
    ax.hist(cds[:, 0], bins=bins, color="#26385c", alpha=0.85, label="nearest")
    ax.set_xlabel("Chamfer distance to the training set (design-space units²)")
    ax.set_ylabel("generated shapes")
    ax.set_title(title or "Shape novelty")
    ax.legend(frameon=False)
    fig.tight_layout()
    path = Path(path)
    make_folder(path.parent)
    fig.savefig(path)
    plt.close(fig)
    return path


def render_pairs(generated_grids: list, training_grids: list, idx: np.ndarray, cds: np.ndarray, path: str | Path,
                 rows: int = 4) -> Path:
    """The generated shapes with the smallest nearest CD beside their nearest training
    shape (top and front projections of each), one row per pair; ``training_grids`` is
    indexed by the ids in ``idx`` (a list, or a dict of store rows)."""
    from PIL import Image, ImageDraw

    from archcomplete.geometry.voxelize import VoxelGrid
    from archcomplete.voxels.preview import PANEL_PX, panel_image, preview_panels

    order = np.argsort(cds[:, 0])[:rows]
    pad, cap = 8, 18
    W = 4 * (PANEL_PX + pad) + pad
    H = len(order) * (PANEL_PX + cap + pad) + pad
    img = Image.new("RGB", (W, H), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    for r, g in enumerate(order):
        y = pad + r * (PANEL_PX + cap + pad)
        pair = [(generated_grids[g], f"generated {g}"), (training_grids[idx[g, 0]], f"training {idx[g, 0]}")]
        for c, (grid, name) in enumerate(pair):
            if not isinstance(grid, VoxelGrid):
                grid = VoxelGrid.design(grid)
            panels = preview_panels(grid)
            for p in range(2):
                x = pad + (2 * c + p) * (PANEL_PX + pad)
                img.paste(panel_image(panels[p][1]), (x, y + cap))
            draw.text((pad + 2 * c * (PANEL_PX + pad), y), f"{name}" + (f"  CD {cds[g, 0]:.2e}" if c == 0 else ""),
                      fill=(0, 0, 0))
    path = Path(path)
    make_folder(path.parent)
    img.save(path)
    return path
