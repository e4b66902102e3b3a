"""PNG previews of a voxel grid: three axis projections and two section cuts, as the
paper's figures show houses (the cuts reveal the interior: rooms must read as voids)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from archcomplete.files import replacing
from archcomplete.geometry.voxelize import VoxelGrid

PANEL_PX = 256


def preview_panels(grid: VoxelGrid, cut_height_m: float = 1.2) -> list[tuple[str, np.ndarray]]:
    """(caption, image rows top-down) for: top, front, side projections; plan and section.
    The view is cropped to a cube around the mass (a house fills a fraction of 48 m)."""
    R = grid.resolution
    mass = np.argwhere(grid.occ)
    if len(mass):
        lo, hi = mass.min(axis=0), mass.max(axis=0)
    else:
        lo = hi = np.array([0, R // 2, R // 2])
    side_len = int(min(R, max(hi - lo) + 1 + 2 * max(2, R // 64)))
    start = np.clip((lo + hi) // 2 - side_len // 2, 0, R - side_len)
    start[0] = 0 if lo[0] < side_len // 8 else min(start[0], lo[0])
    start[0] = min(start[0], R - side_len)
    sl = tuple(slice(int(s), int(s) + side_len) for s in start)
    occ = grid.occ[sl]
    z_cut = int(min(side_len - 1, lo[0] - start[0] + round(cut_height_m / grid.pitch_m)))
    y_cut = int((lo[1] + hi[1]) // 2 - start[1])
    top = occ.mean(axis=0)[::-1]                       # rows: y (north up), cols: x
    front = occ.mean(axis=1)[::-1]                     # rows: z (up), cols: x
    side = occ.mean(axis=2)[::-1]                      # rows: z, cols: y
    plan = occ[z_cut][::-1].astype(float)
    section = occ[:, y_cut, :][::-1].astype(float)
    return [("top (mean over z)", top), ("front (mean over y)", front), ("side (mean over x)", side),
            (f"plan cut z={(z_cut + start[0]) * grid.pitch_m:.2f} m", plan),
            (f"section cut y={(y_cut + start[1]) * grid.pitch_m:.2f} m", section)]


def panel_image(a: np.ndarray) -> Image.Image:
    shade = np.where(a > 0, 0.15 + 0.85 * np.sqrt(np.clip(a / max(a.max(), 1e-9), 0, 1)), 0.0)
    rgb = np.empty(a.shape + (3,), dtype=np.uint8)
    bg = np.array([246, 244, 238])
    ink = np.array([38, 56, 92])
    rgb[:] = (bg * (1 - shade[..., None]) + ink * shade[..., None]).astype(np.uint8)
    return Image.fromarray(rgb).resize((PANEL_PX, PANEL_PX), Image.NEAREST)


def write_preview(grid: VoxelGrid, path: str | Path, title: str = "") -> Path:
    """Write the five panels side by side with captions as one PNG (atomically)."""
    path = Path(path)
    panels = preview_panels(grid)
    pad, cap = 8, 18
    head = 22 if title else 0
    W = len(panels) * (PANEL_PX + pad) + pad
    H = head + PANEL_PX + cap + 2 * pad
    img = Image.new("RGB", (W, H), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    if title:
        draw.text((pad, 6), title, fill=(0, 0, 0))
    for k, (caption, arr) in enumerate(panels):
        x = pad + k * (PANEL_PX + pad)
        img.paste(panel_image(arr), (x, head + pad))
        draw.rectangle([x - 1, head + pad - 1, x + PANEL_PX, head + pad + PANEL_PX], outline=(180, 180, 180))
        draw.text((x, head + pad + PANEL_PX + 4), caption, fill=(40, 40, 40))
    with replacing(path) as tmp:
        img.save(tmp, format="PNG")
    return path
