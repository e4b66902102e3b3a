"""Surface points of a voxel grid for the point-cloud metrics: 2048 per shape, seeded, in
design-space units (metres / 48, so a 64^3 and a 512^3 grid of one house agree), x, y, z.

``faces`` samples the exposed voxel faces (every face between mass and void, equal areas,
so uniform over the surface); ``mc`` samples the marching-cubes surface (scikit-image) by
area. Never normalised per shape: scale matters (DESIGN.md §5).
"""

from __future__ import annotations

import numpy as np

from archcomplete.errors import OptionError

N_POINTS = 2048


def voxel_faces(occ: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min corners (F, 3) in voxel units [z, y, x], normal axes (F,)) of the exposed faces."""
    from archcomplete.voxels.surface import exposed_faces

    corners, axes, _ = exposed_faces(occ)
    return corners, axes


def sample_points(occ: np.ndarray, n: int = N_POINTS, seed: int = 0, method: str = "faces") -> np.ndarray:
    """(n, 3) x, y, z surface points in [0, 1] (the 48 m design cube) of a cubic grid."""
    occ = np.asarray(occ, bool)
    R = occ.shape[0]
    if occ.shape != (R, R, R):
        raise ValueError(f"expected a cubic grid, got {occ.shape}")
    if not occ.any():
        raise OptionError("an empty grid has no surface to sample")
    rng = np.random.default_rng(seed)
    if method == "faces":
        corners, axes = voxel_faces(occ)
        pick = rng.integers(0, len(corners), n)
        pts = corners[pick].copy()
        uv = rng.random((n, 2))
        for axis in range(3):                          # spread over the two in-plane axes
            sel = axes[pick] == axis
            others = [a for a in range(3) if a != axis]
            pts[np.ix_(sel, others)] += uv[sel]
        zyx = pts
    elif method == "mc":
        import trimesh
        from skimage.measure import marching_cubes

        verts, faces, _, _ = marching_cubes(np.pad(occ, 1).astype(np.float32), level=0.5)
        mesh = trimesh.Trimesh(verts - 1 + 0.5, faces, process=False)
        zyx, _ = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2 ** 31)))
    else:
        raise ValueError(f"unknown method {method!r} (faces or mc)")
    return (np.asarray(zyx)[:, ::-1] / R).astype(np.float64)
