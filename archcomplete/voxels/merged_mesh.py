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
    verts, faces = _triangulate(_rectangles(xyz), max(xyz.shape) + 1)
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


def _corners(rects: np.ndarray) -> np.ndarray:
    """(n, 4, 3) the rectangles' corners (x, y, z), counter-clockwise about +d."""
    n = rects.shape[0]
    d, plane, a0, b0, a1, b1 = (rects[:, k] for k in (0, 2, 3, 4, 5, 6))
    rows, four = np.arange(n)[:, None], np.arange(4)[None, :]
    c = np.empty((n, 4, 3), np.int64)
    c[rows, four, d[:, None]] = plane[:, None]
    c[rows, four, ((d + 1) % 3)[:, None]] = np.stack([a0, a1, a1, a0], axis=1)
    c[rows, four, ((d + 2) % 3)[:, None]] = np.stack([b0, b0, b1, b1], axis=1)
    return c


def _triangulate(rects: np.ndarray, M: int) -> tuple[np.ndarray, np.ndarray]:
    """Split every side at the rectangle corners on it and fan each rectangle (module
    docstring). Each corner is placed once, by NumPy's sort, among the distinct points (its
    vertex id, points in key order) and, per axis, among the points sorted along their grid
    lines: a side's inner points are then the entries between its two ends, with no search
    (binary searches per side and per vertex, and numba's slower sorts, took ~4 us a
    rectangle; a noisy 64^3 design has ~200k)."""
    corners = _corners(rects)
    flat = corners.reshape(-1, 3)
    points, vertex = np.unique((flat[:, 0] * M + flat[:, 1]) * M + flat[:, 2], return_inverse=True)
    vertex = vertex.ravel()
    x, y, z = points // (M * M), (points // M) % M, points % M
    # the distinct points along the grid lines on each axis: sorted by the line (the other two
    # coordinates), then the position; along z that is the points' own order
    on_line = np.empty((3, flat.shape[0]), np.int64)      # corner j's place along its line, per axis
    line_vertex = np.empty((3, points.shape[0]), np.int64)  # the vertex at each place
    orders = (np.argsort((y * M + z) * M + x), np.argsort((z * M + x) * M + y), np.arange(points.shape[0]))
    for axis, order in enumerate(orders):
        rank = np.empty_like(order)
        rank[order] = np.arange(order.shape[0])
        on_line[axis] = rank[vertex]
        line_vertex[axis] = order
    faces, centres = _fan(rects[:, 1], flat, vertex, on_line, line_vertex, points.shape[0], 4 * (2 * M + 2))
    verts = np.empty((points.shape[0] + centres.shape[0], 3))
    verts[:points.shape[0]] = np.stack([x, y, z], axis=1)
    verts[points.shape[0]:] = (corners[centres, 0] + corners[centres, 2]) / 2.0
    return verts, faces


@njit(cache=True)
def _fan(sign, flat, vertex, on_line, line_vertex, n_grid, max_loop):  # noqa: C901  (one sweep per rectangle)
    """(triangles, the rectangles fanned from an added centre vertex, in order): each
    rectangle's loop of vertex ids (corners and the corners of others on its sides), fanned
    from a corner whose two sides were not split, or else from its centre (id n_grid + k)."""
    n = sign.shape[0]
    ids = np.empty(max_loop, np.int64)
    at = np.empty(5, np.int64)                # where each corner sits in the loop (and the end)
    faces = np.empty((max(16, 4 * n), 3), np.int64)
    n_tris = 0
    centres = np.empty(n, np.int64)
    n_centres = 0
    for i in range(n):
        count = 0
        for e in range(4):
            jp, jq = 4 * i + e, 4 * i + (e + 1) % 4
            at[e] = count
            ids[count] = vertex[jp]
            count += 1
            axis = 0
            while flat[jp, axis] == flat[jq, axis]:
                axis += 1
            ip, iq = on_line[axis, jp], on_line[axis, jq]
            step = 1 if iq > ip else -1
            for k in range(ip + step, iq, step):
                ids[count] = line_vertex[axis, k]
                count += 1
        at[4] = count
        if n_tris + count > faces.shape[0]:
            grown = np.empty((2 * faces.shape[0] + count, 3), np.int64)
            grown[:n_tris] = faces[:n_tris]
            faces = grown
        flip = sign[i] < 0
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
                faces[n_tris, 0] = ids[p0]
                faces[n_tris, 1] = v if flip else u
                faces[n_tris, 2] = u if flip else v
                n_tris += 1
            continue
        centre = n_grid + n_centres
        centres[n_centres] = i
        n_centres += 1
        for j in range(count):
            u, v = ids[j], ids[(j + 1) % count]
            faces[n_tris, 0] = centre
            faces[n_tris, 1] = v if flip else u
            faces[n_tris, 2] = u if flip else v
            n_tris += 1
    return faces[:n_tris].copy(), centres[:n_centres].copy()
