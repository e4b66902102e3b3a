"""glTF positions stored as normalised integers (``KHR_mesh_quantization``), made floats.

The extension lets a POSITION accessor hold bytes or shorts, normalised (read as value / 127
or / 32767) or not, with the node's transform scaling them back to metres. trimesh reads the
integers but ignores ``normalized``, so a normalised file (``gltfpack -vpn``) came in 32767
times too large: "house spans 3.277e+05 m, outside the plausible 2-200 m". Such accessors are
decoded here (``GltfBuffers.accessor`` applies the rule) into a float32 buffer that the
file's JSON then names instead, and trimesh reads that JSON."""

from __future__ import annotations

import base64
import copy
import json
import struct
from pathlib import Path

import numpy as np

from archcomplete.geometry.gltf_instances import GLB_BIN_CHUNK, GLB_JSON_CHUNK, GltfBuffers, glb_binary_chunk

_FLOAT = 5126


def normalised_positions(tree: dict) -> list[int]:
    """The accessors that primitives use as normalised integer POSITIONs (a Draco-compressed
    primitive's are decoded by Draco, not from its accessor, and are left to it)."""
    accessors = tree.get("accessors", [])
    found: set[int] = set()
    for mesh in tree.get("meshes", []) or []:
        for primitive in (mesh.get("primitives", []) or []) if isinstance(mesh, dict) else []:
            if not isinstance(primitive, dict) or "KHR_draco_mesh_compression" in (primitive.get("extensions") or {}):
                continue
            index = (primitive.get("attributes") or {}).get("POSITION")
            if isinstance(index, int) and 0 <= index < len(accessors) and accessors[index].get("normalized") \
                    and accessors[index].get("componentType") != _FLOAT:
                found.add(index)
    return sorted(found)


def with_float_positions(path: Path, tree: dict, indices: list[int]) -> bytes:
    """The file (a .glb's bytes, or a .gltf's JSON) with accessors ``indices`` decoded into a
    buffer of float32 given as a data URI, every other buffer as it was."""
    buffers = GltfBuffers(path, tree)
    values = [buffers.accessor(i, "VEC3", "a POSITION").astype(np.float32) for i in indices]
    tree = copy.deepcopy(tree)
    data = b"".join(v.tobytes() for v in values)
    tree.setdefault("buffers", []).append({"byteLength": len(data), "uri": "data:application/octet-stream;base64,"
                                           + base64.b64encode(data).decode()})
    views = tree.setdefault("bufferViews", [])
    offset = 0
    for index, v in zip(indices, values):
        views.append({"buffer": len(tree["buffers"]) - 1, "byteOffset": offset, "byteLength": v.nbytes})
        offset += v.nbytes
        accessor = tree["accessors"][index]
        for key in ("normalized", "byteOffset", "sparse"):
            accessor.pop(key, None)
        accessor.update(bufferView=len(views) - 1, componentType=_FLOAT,
                        min=v.min(axis=0).tolist(), max=v.max(axis=0).tolist())
    text = json.dumps(tree).encode()
    if path.suffix.lower() != ".glb":
        return text
    text += b" " * (-len(text) % 4)
    binary = glb_binary_chunk(path)
    chunks = struct.pack("<II", len(text), GLB_JSON_CHUNK) + text
    if binary:
        binary += b"\0" * (-len(binary) % 4)
        chunks += struct.pack("<II", len(binary), GLB_BIN_CHUNK) + binary
    return b"glTF" + struct.pack("<II", 2, 12 + len(chunks)) + chunks
