"""Binary PLY files whose faces are polygons of mixed sizes, which trimesh cannot read.

trimesh reads a binary PLY's list properties as if every row had the first row's length, so a
file mixing quads with an n-gon (Blender's PLY export of any model with a cylinder or an
n-gon cap) is refused as "PLY is unexpected length!". Written by hand because the other
reader at hand, pymeshlab, crashes the process on a cut header. The file is walked row by row
with every length checked, so a damaged file is refused with its reason, and polygons are
split into triangles inside them (``geometry.polygons``; their winding, which the solid fill
counts, is kept)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from archcomplete.geometry.polygons import triangulate

_TYPES = {"char": "b", "int8": "b", "uchar": "B", "uint8": "B", "short": "h", "int16": "h", "ushort": "H",
          "uint16": "H", "int": "i", "int32": "i", "uint": "I", "uint32": "I", "float": "f", "float32": "f",
          "double": "d", "float64": "d"}


def _header(data: bytes) -> tuple[str, list[tuple[str, int, list[tuple]]], int]:
    """(byte order, [(element, count, [(property, type) or (property, count type, item type)])],
    the offset of the body)."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError("no PLY header")
    body = data.index(b"\n", end) + 1
    order = ""
    elements: list[tuple[str, int, list[tuple]]] = []
    for line in data[:end].decode("latin-1").splitlines():
        words = line.split()
        if not words or words[0] in ("ply", "comment", "obj_info"):
            continue
        if words[0] == "format":
            order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(words[1], "")
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            if words[1] == "list":
                elements[-1][2].append((words[4], _TYPES[words[2]], _TYPES[words[3]]))
            else:
                elements[-1][2].append((words[2], _TYPES[words[1]]))
    if not order:
        raise ValueError("not a binary PLY")
    return order, elements, body


def read_polygon_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) float64, triangles (m, 3) int64) of a binary PLY of any polygons."""
    data = path.read_bytes()
    order, elements, pos = _header(data)
    vertices: np.ndarray | None = None
    faces: list[np.ndarray] | None = None
    for name, count, props in elements:
        if count < 0 or count > len(data):
            raise ValueError(f"element {name} claims {count} rows")
        if all(len(p) == 2 for p in props):     # fixed rows: read at once
            dtype = np.dtype([(p[0], order + p[1]) for p in props])
            if pos + count * dtype.itemsize > len(data):
                raise ValueError(f"element {name} runs past the end of the file")
            rows = np.frombuffer(data, dtype, count, pos)
            pos += count * dtype.itemsize
            if name == "vertex":
                vertices = np.stack([rows[a].astype(np.float64) for a in ("x", "y", "z")], axis=1)
            continue
        polygons = []
        for _ in range(count):
            for prop in props:
                if len(prop) == 2:
                    pos += struct.calcsize(order + prop[1])
                    continue
                (n,) = struct.unpack_from(order + prop[1], data, pos)
                pos += struct.calcsize(order + prop[1])
                size = struct.calcsize(order + prop[2])
                if pos + n * size > len(data):
                    raise ValueError(f"element {name} runs past the end of the file")
                if name == "face" and prop[0] in ("vertex_indices", "vertex_index"):
                    polygons.append(np.frombuffer(data, order + prop[2], n, pos).astype(np.int64))
                pos += n * size
        if name == "face":
            faces = [p for p in polygons if len(p) >= 3]
    if pos != len(data):
        raise ValueError(f"the header describes {pos} bytes, the file has {len(data)}")
    if vertices is None or faces is None:
        raise ValueError("no vertex or face element")
    if any(len(p) and (p.min() < 0 or p.max() >= len(vertices)) for p in faces):
        raise ValueError("a face refers to a vertex the file does not have")
    pieces = [p[local] for p, local in zip(faces, triangulate(vertices, faces))]
    return vertices, np.concatenate(pieces) if pieces else np.zeros((0, 3), np.int64)
