"""Polygons into triangles that stay inside them.

trimesh splits an OBJ's polygons into fans from their first corner, which is right only for a
convex polygon: the fan of an L-shaped floor slab or roof, which Blender and SketchUp write as
one n-gon, covers the notch too. The solid fill still counts the right winding (the fan's
extra triangles cancel), but the surface rule marks every voxel they pass through: an L-shaped
block 3.3 m high came out 16 voxels larger at 64^3, and 756 at 512^3, than its twin in proper
triangles. A convex polygon keeps its fan, so such files read as before; a concave one is
ear-clipped (mapbox_earcut, which trimesh itself uses for its polygons) in its own plane, each
triangle wound as the polygon is. Used for an OBJ's polygons of five or more corners
(``mesh_io``) and every polygon of a PLY that trimesh cannot read (``ply_polygons``)."""

from __future__ import annotations

import numpy as np


def triangulate(vertices: np.ndarray, polygons: list[np.ndarray]) -> list[np.ndarray]:
    """For each polygon (vertex indices into ``vertices``, in the file's winding), its
    triangles as (n - 2, 3) positions in the polygon (0 its first vertex): a fan when it is
    convex, ear clipping when not."""
    out: list[np.ndarray] = [np.zeros((0, 3), np.int64)] * len(polygons)
    for size, rows in _by_size(polygons).items():
        if size >= 3:
            local = _local_triangles(vertices[np.stack([polygons[i] for i in rows]).astype(np.int64)])
            for k, row in enumerate(rows):
                out[row] = local[k]
    return out


def triangles_of(vertices: np.ndarray, polygons: list[np.ndarray] | np.ndarray) -> np.ndarray:
    """(m, 3) triangles of polygons read from a file (index arrays of any sizes, or a (k, n)
    array of one size), each checked against the vertices and split inside itself;
    polygons of fewer than 3 corners give none. Grouped by size, not in the file's order."""
    if isinstance(polygons, np.ndarray):
        groups = [polygons.astype(np.int64)] if polygons.size else []
    else:
        groups = [np.stack([polygons[i] for i in rows]).astype(np.int64) for rows in _by_size(polygons).values()]
    groups = [g for g in groups if g.shape[1] >= 3]
    if any(g.min() < 0 or g.max() >= len(vertices) for g in groups):
        raise ValueError("a face refers to a vertex the file does not have")
    pieces = [_split(vertices, g) for g in groups]
    return np.concatenate(pieces) if pieces else np.zeros((0, 3), np.int64)


def _split(vertices: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """(k, n) polygons of one size -> their (k * (n - 2), 3) triangles."""
    if indices.shape[1] == 3:
        return indices
    rows = np.arange(len(indices))[:, None, None]
    return indices[rows, _local_triangles(vertices[indices])].reshape(-1, 3)


def _by_size(polygons: list[np.ndarray]) -> dict[int, list[int]]:
    """The polygons' positions in the list, by their number of corners."""
    by_size: dict[int, list[int]] = {}
    for i, polygon in enumerate(polygons):
        by_size.setdefault(len(polygon), []).append(i)
    return by_size


def _local_triangles(points: np.ndarray) -> np.ndarray:
    """(k, n, 3) polygons of one size -> (k, n - 2, 3) positions in each: its fan when it is
    convex, ear clipping when not."""
    size = points.shape[1]
    local = np.repeat(fan(size)[None], len(points), axis=0)
    if size > 3:
        for k in np.flatnonzero(_concave(points)):
            local[k] = _ear_clipped(points[k])
    return local


def fan(size: int) -> np.ndarray:
    """The (size - 2, 3) fan of a polygon of ``size`` vertices from its first."""
    corner = np.arange(1, size - 1)
    return np.stack([np.zeros_like(corner), corner, corner + 1], axis=1)


def _plane_2d(points: np.ndarray) -> np.ndarray:
    """(k, n, 3) polygons -> (k, n, 2), each seen down its Newell normal, so that the
    polygon's own winding turns counter-clockwise."""
    following = np.roll(points, -1, axis=1)
    normal = np.cross(points, following).sum(axis=1)                    # Newell: twice the vector area
    axis = np.abs(normal).argmax(axis=1)
    keep = np.array([[1, 2], [2, 0], [0, 1]])[axis]                      # the two axes beside the normal's
    flat = np.take_along_axis(points, keep[:, None, :], axis=2)
    flip = normal[np.arange(len(points)), axis] < 0
    flat[flip, :, 0] *= -1
    return flat


def _concave(points: np.ndarray) -> np.ndarray:
    """(k, n, 3) -> (k,) True where a polygon turns clockwise at some vertex (in its plane)."""
    flat = _plane_2d(points)
    edge = np.roll(flat, -1, axis=1) - flat
    turn = edge[:, :, 0] * np.roll(edge, -1, axis=1)[:, :, 1] - edge[:, :, 1] * np.roll(edge, -1, axis=1)[:, :, 0]
    scale = np.abs(edge).max(axis=(1, 2)) ** 2
    return (turn < -1e-12 * scale[:, None]).any(axis=1)


def _ear_clipped(points: np.ndarray) -> np.ndarray:
    """One concave polygon's (n, 3) points -> its triangles by ear clipping; its fan where
    that fails (a polygon that crosses itself), as trimesh would have split it."""
    import mapbox_earcut

    flat = _plane_2d(points[None])[0]
    local = np.asarray(mapbox_earcut.triangulate_float64(flat, np.array([len(points)], np.uint32)), np.int64)
    local = local.reshape(-1, 3)
    if len(local) != len(points) - 2:
        return fan(len(points))
    a, b, c = flat[local[:, 0]], flat[local[:, 1]], flat[local[:, 2]]
    clockwise = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) < 0
    local[clockwise] = local[clockwise][:, ::-1]                       # wound as the polygon is
    return local
