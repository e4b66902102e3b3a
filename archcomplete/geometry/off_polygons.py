"""OFF files of any polygons.

trimesh's OFF reader fails on a file that mixes polygons of five or more corners with others
(a TypeError from numpy: it multiplies the rows as strings), so a model with a hexagonal cap
beside quads did not read at all, and it splits the polygons it does read into fans, which a
concave one overflows. The format is a header, the counts and two plain tables, so it is read
here, every count checked, and its polygons split inside themselves (``geometry.polygons``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from archcomplete.geometry.polygons import triangles_of


def read_off(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) float64, triangles (m, 3) int64) of an OFF file (OFF, COFF, NOFF or
    CNOFF: the colours and normals after a vertex's x y z, and a face's colour, are skipped)."""
    lines = [ln.split("#", 1)[0].split() for ln in path.read_bytes().decode("latin-1").splitlines()]
    filled = [words for words in lines if words]
    rows = iter(filled)
    header = next(rows, [])
    if not header or header[0].upper().lstrip("STCN4") != "OFF":
        raise ValueError("no OFF header")
    counts = header[1:] or next(rows, [])                     # the counts may follow OFF on its line
    if len(counts) < 2:
        raise ValueError("no vertex and face counts")
    n_vertices, n_faces = int(counts[0]), int(counts[1])
    if n_vertices < 0 or n_faces < 0:
        raise ValueError(f"negative counts {n_vertices} and {n_faces}")
    if n_vertices + n_faces > len(filled):               # before a loop of a billion rows that are not there
        raise ValueError(f"it counts {n_vertices} vertices and {n_faces} faces in {len(filled)} lines")
    table = [next(rows, None) for _ in range(n_vertices)]
    if any(row is None or len(row) < 3 for row in table):
        raise ValueError(f"fewer than the {n_vertices} vertices of x y z it counts")
    vertices = np.array([row[:3] for row in table if row is not None], np.float64).reshape(-1, 3)
    polygons = []
    for _ in range(n_faces):
        row = next(rows, None)
        if row is None:
            raise ValueError(f"fewer than the {n_faces} faces it counts")
        corners = int(row[0])
        if corners < 0 or len(row) < corners + 1:
            raise ValueError(f"a face of {corners} corners has {len(row) - 1} numbers")
        polygons.append(np.array(row[1:corners + 1], np.int64))
    return vertices, triangles_of(vertices, polygons)
