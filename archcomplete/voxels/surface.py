"""The surface of a voxel grid: its exposed faces (between mass and void), as used by the
point sampler of the metrics and by the mesh exports — cubic voxel faces as they are, or
a smooth marching-cubes surface (scikit-image)."""

from __future__ import annotations

import numpy as np

from archcomplete.errors import OptionError

# the two in-plane axes of a face normal to each axis; with the corners in this order a
# face whose mass lies below it (outward sign +1) is wound outward once written as x, y, z
_PLANE = {0: (1, 2), 1: (2, 0), 2: (0, 1)}


def exposed_faces(occ: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(min corners (F, 3) [z, y, x] in voxel units, normal axes (F,), outward signs (F,) ±1)."""
    padded = np.pad(np.asarray(occ, bool), 1).astype(np.int8)
    corners, axes, signs = [], [], []
    for axis in range(3):
        d = np.diff(padded, axis=axis)           # -1: mass then void (normal +), +1: void then mass (normal -)
        idx = np.argwhere(d != 0)
        sign = -d[tuple(idx.T)].astype(np.int8)
        # a face between padded layers i and i + 1 along ``axis`` lies at unpadded coordinate i
        # there; along the other axes padded index j covers unpadded [j - 1, j)
        c = idx.astype(np.float64) - 1
        c[:, axis] += 1
        corners.append(c)
        axes.append(np.full(len(idx), axis))
        signs.append(sign)
    return np.concatenate(corners), np.concatenate(axes), np.concatenate(signs)


def voxel_mesh(occ: np.ndarray, pitch_m: float = 1.0, origin_m=(0.0, 0.0, 0.0)):
    """A trimesh of the cubic voxel faces (two triangles each, outward normals), in metres,
    x, y, z. Vertices are shared between faces, so the mesh of a solid is watertight."""
    import trimesh

    corners, axes, signs = exposed_faces(occ)
    quads = np.empty((len(corners), 4, 3))
    for axis in range(3):
        sel = axes == axis
        u, v = _PLANE[axis]
        du = np.zeros(3)
        dv = np.zeros(3)
        du[u] = 1
        dv[v] = 1
        c = corners[sel]
        quads[sel] = np.stack([c, c + du, c + du + dv, c + dv], axis=1)
    flip = signs > 0
    quads[flip] = quads[flip][:, ::-1]
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=0)
    verts_zyx, faces = _shared_vertices(tris.reshape(-1, 3), occ.shape)
    verts = verts_zyx[:, ::-1] * pitch_m + np.asarray(origin_m, float)
    return trimesh.Trimesh(verts, faces, process=False)


def _shared_vertices(points_zyx: np.ndarray, shape) -> tuple[np.ndarray, np.ndarray]:
    """(the distinct corners in [z, y, x] order, each triangle's three indices into them): as
    ``np.unique(points, axis=0, return_inverse=True)``, on one integer key per corner instead
    of rows, which sorts ~20x faster (a dense 64^3 design's GLB took ~10 s in the row sort)."""
    ijk = np.rint(points_zyx).astype(np.int64) + 1          # corners lie on [-1, n + 1] in voxel units
    m = int(max(shape)) + 3
    keys = (ijk[:, 0] * m + ijk[:, 1]) * m + ijk[:, 2]     # z major: the rows' lexicographic order
    uniq, inverse = np.unique(keys, return_inverse=True)
    zyx = np.stack([uniq // (m * m), (uniq // m) % m, uniq % m], axis=1).astype(np.float64) - 1
    return zyx, inverse.reshape(-1, 3)


def smooth_mesh(occ: np.ndarray, pitch_m: float = 1.0, origin_m=(0.0, 0.0, 0.0)):
    """The marching-cubes surface at level 0.5 through the voxel centres, in metres, x, y, z."""
    import trimesh
    from skimage.measure import marching_cubes

    occ = np.asarray(occ, bool)
    if not occ.any():
        raise OptionError("an empty grid has no surface")
    verts, faces, _, _ = marching_cubes(np.pad(occ, 1).astype(np.float32), level=0.5)
    zyx = verts - 1 + 0.5                      # padded sample i is the centre of voxel i - 1
    # swapping [z, y, x] to x, y, z mirrors the winding scikit-image gives: it comes out outward
    return trimesh.Trimesh(zyx[:, ::-1] * pitch_m + np.asarray(origin_m, float), faces, process=False)
