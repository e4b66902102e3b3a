"""PLY files of polygons: binary ones of mixed sizes, which trimesh cannot read, and ASCII ones.

trimesh reads a binary PLY's list properties as if every row had the first row's length, so a
file mixing quads with an n-gon (Blender's PLY export of any model with a cylinder or an
n-gon cap) is refused as "PLY is unexpected length!". Written by hand because the other
reader at hand, pymeshlab, crashes the process on a cut header. trimesh reads an ASCII PLY of
polygons, but splits them into fans, which a concave polygon overflows; it is read here too.
The file is walked row by row
with every length checked, so a damaged file is refused with its reason, and polygons are
split into triangles inside them (``geometry.polygons``; their winding, which the solid fill
counts, is kept)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from archcomplete.geometry.polygons import triangles_of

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
            order = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": "ascii"}.get(words[1], "")
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            if words[1] == "list":
                elements[-1][2].append((words[4], _TYPES[words[2]], _TYPES[words[3]]))
            else:
                elements[-1][2].append((words[2], _TYPES[words[1]]))
    if not order:
        raise ValueError("a format that is not ascii or binary")
    return order, elements, body


def is_ascii_ply(path: Path) -> bool:
    """Whether the PLY's header says ascii (read here: trimesh reads it, but splits its
    polygons into fans that a concave one overflows)."""
    with open(path, "rb") as fh:
        head = fh.read(512)
    return head.startswith(b"ply") and b"format ascii" in head


def read_polygon_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) float64, triangles (m, 3) int64) of a PLY of any polygons."""
    data = path.read_bytes()
    order, elements, pos = _header(data)
    if order == "ascii":
        points, corners = _ascii_body(data[pos:], elements)
        return points, triangles_of(points, corners)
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
            faces = polygons
    points, corners = _whole(pos, len(data), "bytes", vertices, faces)
    return points, triangles_of(points, corners)


def _ascii_body(body: bytes, elements: list[tuple[str, int, list[tuple]]]
                ) -> tuple[np.ndarray, list[np.ndarray] | np.ndarray]:
    """(vertices, polygons) of an ASCII PLY's body, read as the stream of numbers it is."""
    words = body.split()
    pos = 0
    vertices: np.ndarray | None = None
    faces: list[np.ndarray] | np.ndarray | None = None
    for name, count, props in elements:
        if all(len(p) == 2 for p in props):     # fixed rows: read at once
            width = len(props)
            if pos + count * width > len(words):
                raise ValueError(f"element {name} runs past the end of the file")
            if name == "vertex":
                columns = [p[0] for p in props]
                if not {"x", "y", "z"} <= set(columns):
                    raise ValueError("a vertex element without x, y and z")
                rows = np.array(words[pos:pos + count * width], np.float64).reshape(count, width)
                vertices = rows[:, [columns.index(a) for a in ("x", "y", "z")]]
            pos += count * width
            continue
        if name == "face" and len(props) == 1 and count and pos < len(words):
            block = _one_size_block(words, pos, count)            # the common case, read at once
            if block is not None:
                faces, pos = block[:, 1:], pos + block.size
                continue
        polygons, pos = _walk_rows(words, pos, name, count, props)
        if name == "face":
            faces = polygons
    return _whole(pos, len(words), "numbers", vertices, faces)


def _whole(pos: int, size: int, unit: str, vertices: np.ndarray | None, faces: list[np.ndarray] | np.ndarray | None
           ) -> tuple[np.ndarray, list[np.ndarray] | np.ndarray]:
    """(vertices, faces) once the body has been read to its end, and held both."""
    if pos != size:
        raise ValueError(f"the header describes {pos} {unit}, the file has {size}")
    if vertices is None or faces is None:
        raise ValueError("no vertex or face element")
    return vertices, faces


def _one_size_block(words: list[bytes], pos: int, count: int) -> np.ndarray | None:
    """The (count, 1 + n) rows of a face list from ``pos`` when every row counts the same n
    corners; None when they do not (the rows are then walked one by one)."""
    try:
        corners = int(words[pos])
        end = pos + count * (corners + 1)
        if corners < 0 or end > len(words):
            return None
        block = np.array(words[pos:end], np.int64).reshape(count, corners + 1)
    except ValueError:
        return None
    return block if (block[:, 0] == corners).all() else None


def _walk_rows(words: list[bytes], pos: int, name: str, count: int, props: list[tuple]
               ) -> tuple[list[np.ndarray], int]:
    """An element's rows of lists walked one by one from ``pos``: (the faces' corner lists,
    the position after the element)."""
    polygons: list[np.ndarray] = []
    for _ in range(count):
        for prop in props:
            if pos >= len(words):
                raise ValueError(f"element {name} runs past the end of the file")
            if len(prop) == 2:
                pos += 1
                continue
            n = int(words[pos])
            if n < 0 or pos + 1 + n > len(words):
                raise ValueError(f"element {name} runs past the end of the file")
            if name == "face" and prop[0] in ("vertex_indices", "vertex_index"):
                polygons.append(np.array(words[pos + 1:pos + 1 + n], np.int64))
            pos += 1 + n
    return polygons, pos
