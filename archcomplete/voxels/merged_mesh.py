"""The exact surface of a voxel set with its coplanar faces merged into rectangles, and still
watertight: what an IFC face set or a viewer's mesh needs at 512^3, where one quad per voxel
face (``surface.voxel_mesh``) runs to millions of triangles.

Merging faces into rectangles leaves T-junctions: a neighbour's corner in the middle of a
rectangle's side, where the two surfaces would not share an edge. Every rectangle's sides are
therefore split at every rectangle corner lying on them (looked up along the grid line the side
lies on), and the rectangle is fanned from a corner whose two sides were not split (no
triangle is then degenerate), or, where every corner has a split side, from its centre. Each unit edge of the
surface then belongs to the same faces as in the per-voxel mesh, so the directed edges balance
exactly (closed, outward normals), and every vertex is on the grid (corners whole voxels,
centres half voxels).

Why not a boolean union of boxes (manifold3d): on voxel sets that touch along edges it put a
vertex off the grid and left zero-area slivers, and it took seconds per noisy element.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def merged_voxel_mesh(occ: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) float64 x, y, z in voxel units, triangles (m, 3) int64) of the
    exposed faces of ``occ`` ([z, y, x] bool; voxel (z, y, x) spans [x, x+1] x [y, y+1] x
    [z, z+1]), coplanar faces merged, watertight, wound outward."""
    occ = np.asarray(occ, bool)
    if not occ.any():
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    nz = np.argwhere(occ)
    lo, hi = nz.min(axis=0), nz.max(axis=0) + 1
    box = occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    xyz = np.ascontiguousarray(np.pad(box, 1).transpose(2, 1, 0))   # [x, y, z], padded by one void voxel
    verts, faces = _triangulate(_rectangles(xyz), np.int64(max(xyz.shape) + 1))
    return verts - 1.0 + lo[::-1], faces                            # undo the padding and the crop


def _rectangles(xyz: np.ndarray) -> np.ndarray:
    """Exposed faces merged per plane: rows (d, s, plane, a0, b0, a1, b1) with d the normal
    axis (0 x, 1 y, 2 z), s = +1 / -1 its outward sign, plane its coordinate, and [a0, a1) x
    [b0, b1) the rectangle over the axes a = (d + 1) % 3, b = (d + 2) % 3."""
    rows = []
    for d in range(3):
        view = np.ascontiguousarray(xyz.transpose(d, (d + 1) % 3, (d + 2) % 3))   # [normal, a, b]
        rows.append(_plane_rectangles(view, d))
    return np.concatenate(rows)


@njit(cache=True)
def _plane_rectangles(m, d):  # noqa: C901  (one sweep over the plane's cells)
    """The rectangles of ``_rectangles`` with normal axis ``d``, ``m`` indexed [normal, a, b]:
    in each plane, greedy (along b, then rows along a) over the exposed faces."""
    _, na, nb = m.shape
    face = np.zeros((na, nb), np.bool_)
    used = np.zeros((na, nb), np.bool_)
    out = []
    for s in (1, -1):
        for k in range(1, m.shape[0] - 1):
            any_face = False
            for ia in range(na):
                for ib in range(nb):
                    f = m[k, ia, ib] and not m[k + s, ia, ib]
                    face[ia, ib] = f
                    used[ia, ib] = False
                    any_face = any_face or f
            if not any_face:
                continue
            plane = k + 1 if s > 0 else k
            for ia in range(na):
                for ib in range(nb):
                    if not face[ia, ib] or used[ia, ib]:
                        continue
                    ib1 = ib + 1
                    while ib1 < nb and face[ia, ib1] and not used[ia, ib1]:
                        ib1 += 1
                    ia1 = ia + 1
                    while ia1 < na:
                        ok = True
                        for j in range(ib, ib1):
                            if not face[ia1, j] or used[ia1, j]:
                                ok = False
                                break
                        if not ok:
                            break
                        ia1 += 1
                    for i in range(ia, ia1):
                        for j in range(ib, ib1):
                            used[i, j] = True
                    out.append((d, s, plane, ia, ib, ia1, ib1))
    return rows_as_array(out, 7)


@njit(cache=True)
def rows_as_array(rows, width):
    """A numba list of ``width``-tuples of ints as an (n, width) int64 array (numba builds no
    array from a list of tuples itself)."""
    res = np.empty((len(rows), width), np.int64)
    for i in range(len(rows)):
        for c in range(width):
            res[i, c] = rows[i][c]
    return res


@njit(cache=True, inline="always")
def _point_key(p, M):
    return (p[0] * M + p[1]) * M + p[2]


@njit(cache=True, inline="always")
def _line_key(p, axis, M):
    """Key of point p on the grid line along ``axis`` through it: the line, then the position."""
    o1 = (axis + 1) % 3
    o2 = (axis + 2) % 3
    return (p[o1] * M + p[o2]) * M + p[axis]


@njit(cache=True)
def _corners(r):
    """The rectangle's four corners (x, y, z), counter-clockwise about +d."""
    d, plane, a0, b0, a1, b1 = r[0], r[2], r[3], r[4], r[5], r[6]
    a = (d + 1) % 3
    b = (d + 2) % 3
    c = np.empty((4, 3), np.int64)
    for i in range(4):
        c[i, d] = plane
    c[0, a] = a0; c[0, b] = b0
    c[1, a] = a1; c[1, b] = b0
    c[2, a] = a1; c[2, b] = b1
    c[3, a] = a0; c[3, b] = b1
    return c


@njit(cache=True)
def _triangulate(rects, M):  # noqa: C901  (one sweep over a rectangle's edges)
    n = rects.shape[0]
    corners = np.empty((n, 4, 3), np.int64)
    for i in range(n):
        corners[i] = _corners(rects[i])
    flat = corners.reshape(-1, 3)
    # every corner, on each of its three grid lines, sorted: a side's inner points are a range
    lines = np.empty((3, flat.shape[0]), np.int64)
    for axis in range(3):
        for j in range(flat.shape[0]):
            lines[axis, j] = _line_key(flat[j], axis, M)
    lines_sorted = [np.unique(lines[axis]) for axis in range(3)]
    pkeys = np.empty(flat.shape[0], np.int64)
    for j in range(flat.shape[0]):
        pkeys[j] = _point_key(flat[j], M)
    ukeys = np.unique(pkeys)
    n_grid = ukeys.shape[0]
    loop = np.empty((4 * (2 * M + 2), 3), np.int64)
    tris = []
    centres = []
    for i in range(n):
        c = corners[i]
        count = 0
        at = np.empty(5, np.int64)            # where each corner sits in the loop (and the end)
        for e in range(4):
            p, q = c[e], c[(e + 1) % 4]
            at[e] = count
            loop[count] = p
            count += 1
            axis = 0
            while p[axis] == q[axis]:
                axis += 1
            lo, hi = min(p[axis], q[axis]), max(p[axis], q[axis])
            arr = lines_sorted[axis]
            base = _line_key(p, axis, M) - p[axis]
            i0 = np.searchsorted(arr, base + lo + 1)
            i1 = np.searchsorted(arr, base + hi)
            step = 1 if q[axis] > p[axis] else -1
            js = range(i0, i1) if step > 0 else range(i1 - 1, i0 - 1, -1)
            for j in js:
                pt = p.copy()
                pt[axis] = arr[j] - base
                loop[count] = pt
                count += 1
        at[4] = count
        ids = np.empty(count, np.int64)
        for j in range(count):
            ids[j] = np.searchsorted(ukeys, _point_key(loop[j], M))
        flip = rects[i, 1] < 0
        apex = -1                             # a corner whose two sides were not split
        for e in range(4):
            before = at[e] - at[e - 1] if e else at[4] - at[3]          # the side ending at corner e
            if at[e + 1] - at[e] == 1 and before == 1:
                apex = e
                break
        if apex >= 0:                         # fan from it: no triangle degenerate, count - 2 of them
            p0 = at[apex]
            for j in range(1, count - 1):
                u, v = ids[(p0 + j) % count], ids[(p0 + j + 1) % count]
                if flip:
                    tris.append((ids[p0], v, u))
                else:
                    tris.append((ids[p0], u, v))
            continue
        centre = n_grid + len(centres)
        centres.append(i)
        for j in range(count):
            u, v = ids[j], ids[(j + 1) % count]
            if flip:
                tris.append((centre, v, u))
            else:
                tris.append((centre, u, v))
    verts = np.empty((n_grid + len(centres), 3))
    for j in range(n_grid):
        k = ukeys[j]
        verts[j, 2] = k % M
        verts[j, 1] = (k // M) % M
        verts[j, 0] = k // (M * M)
    for j in range(len(centres)):
        c = corners[centres[j]]
        for ax in range(3):
            verts[n_grid + j, ax] = (c[0, ax] + c[2, ax]) / 2.0
    faces = np.empty((len(tris), 3), np.int64)
    for j in range(len(tris)):
        faces[j, 0] = tris[j][0]
        faces[j, 1] = tris[j][1]
        faces[j, 2] = tris[j][2]
    return verts, faces
