"""glTF GPU instancing (``EXT_mesh_gpu_instancing``): the placements of a node's copies.

A node with this extension draws its mesh once per instance, each placed by the TRANSLATION,
ROTATION and SCALE accessors it names, in the node's own frame. trimesh does not read the
extension, so such a file read as one copy per node: five columns, or a row of repeated roof
trusses, came back as one, with no word. Blender exports with "GPU Instances", and
``gltfpack -mi``, write it. trimesh keeps the extension's JSON on the node's graph edge but
not the accessors it names, so they are read here from the file's buffers (little-endian, as
glTF has them), with the types the extension and ``KHR_mesh_quantization`` allow."""

from __future__ import annotations

import base64
import struct
from pathlib import Path

import numpy as np
import trimesh

EXTENSION = "EXT_mesh_gpu_instancing"
GLB_JSON_CHUNK, GLB_BIN_CHUNK = 0x4E4F534A, 0x004E4942     # a .glb's chunk types: "JSON", "BIN\0"

_COMPONENTS = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_ATTRIBUTES = {"TRANSLATION": "VEC3", "ROTATION": "VEC4", "SCALE": "VEC3"}


class GltfBuffers:
    """The binary buffers of one glTF file, each read on first use."""

    def __init__(self, path: Path, tree: dict):
        self.path, self.tree = path, tree
        self._cache: dict[int, bytes] = {}

    def buffer(self, index: int) -> bytes:
        if index not in self._cache:
            self._cache[index] = self._read(index)
        return self._cache[index]

    def _read(self, index: int) -> bytes:
        buffers = self.tree.get("buffers", [])
        if not isinstance(index, int) or not 0 <= index < len(buffers):
            raise ValueError(f"an accessor names buffer {index!r}, which the file does not have")
        uri = buffers[index].get("uri")
        if uri is None:   # a .glb's own BIN chunk
            return glb_binary_chunk(self.path)
        if uri.startswith("data:"):
            return base64.b64decode(uri.split(",", 1)[1])
        beside = (self.path.parent / uri).resolve()
        if not beside.is_file():
            raise ValueError(f"buffer {index}'s file {uri} is not beside the file")
        return beside.read_bytes()

    def accessor(self, index: int, kind: str, user: str = EXTENSION) -> np.ndarray:
        """(count, width) float64 values of accessor ``index`` of type ``kind``; normalised
        integers scaled to [-1, 1] or [0, 1] as the glTF specification says. ``user``: what
        names the accessor, for the refusals."""
        accessors = self.tree.get("accessors", [])
        if not isinstance(index, int) or not 0 <= index < len(accessors):
            raise ValueError(f"{user} names accessor {index!r}, which the file does not have")
        acc = accessors[index]
        if acc.get("type") != kind or acc.get("componentType") not in _COMPONENTS:
            raise ValueError(f"accessor {index} is {acc.get('type')} of component type {acc.get('componentType')}, "
                             f"expected {kind}")
        if "sparse" in acc:
            raise ValueError(f"accessor {index} is sparse, which this reader does not read for {user}")
        count, width = int(acc.get("count", 0)), _WIDTH[kind]
        dtype = np.dtype(_COMPONENTS[acc["componentType"]])
        if "bufferView" not in acc:   # no data: all zeros, by the specification
            values = np.zeros((count, width))
        else:
            view = self.tree.get("bufferViews", [])[acc["bufferView"]]
            data = self.buffer(view.get("buffer", 0))
            start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
            stride = int(view.get("byteStride", 0)) or dtype.itemsize * width
            if count < 1 or not dtype.itemsize * width <= stride <= 252:
                raise ValueError(f"accessor {index} has count {count} and stride {stride}, outside the glTF rules")
            end = start + stride * (count - 1) + dtype.itemsize * width
            if start < 0 or end > min(len(data), int(view.get("byteOffset", 0)) + int(view.get("byteLength", 0))):
                raise ValueError(f"accessor {index} runs past the end of its buffer view")
            raw = np.lib.stride_tricks.as_strided(np.frombuffer(data, np.uint8, end - start, start),
                                                  (count, width * dtype.itemsize), (stride, 1))
            values = np.ascontiguousarray(raw).view(dtype).reshape(count, width).astype(np.float64)
        if acc.get("normalized") and dtype.kind in "iu":
            bound = float(np.iinfo(dtype).max)
            values = np.maximum(values / bound, -1.0)
        return values


def glb_binary_chunk(path: Path) -> bytes:
    """The BIN chunk of a .glb (after its JSON chunk); empty when it has none."""
    with open(path, "rb") as fh:
        fh.seek(12)
        json_length, _ = struct.unpack("<II", fh.read(8))
        fh.seek(20 + json_length)
        head = fh.read(8)
        if len(head) < 8:
            return b""
        length, kind = struct.unpack("<II", head)
        if kind != GLB_BIN_CHUNK:
            return b""
        data = fh.read(length)
    if len(data) < length:
        raise ValueError(f"its BIN chunk claims {length} bytes, the file holds {len(data)}")
    return data


class TooManyInstances(ValueError):
    """A node's instances number more than the caller takes."""


def instance_matrices(buffers: GltfBuffers, extension: dict, max_count: int | None = None) -> np.ndarray:
    """(k, 4, 4) placements of a node's instances in the node's frame: T * R * S. More than
    ``max_count`` raise ``TooManyInstances`` before any is read: an accessor with no data is
    zeros of the count it claims, so a 1 kB file claimed 20 million instances in 2.7 GB."""
    attributes = extension.get("attributes") if isinstance(extension, dict) else None
    if not isinstance(attributes, dict) or not set(attributes) & set(_ATTRIBUTES):
        raise ValueError(f"{EXTENSION} on a node names none of TRANSLATION, ROTATION, SCALE")
    accessors = buffers.tree.get("accessors", [])
    for name, index in attributes.items():
        if name in _ATTRIBUTES and isinstance(index, int) and 0 <= index < len(accessors) and max_count is not None:
            claimed = accessors[index].get("count", 0)
            if isinstance(claimed, int) and claimed > max_count:
                raise TooManyInstances(f"{claimed} instances")
    values = {name: buffers.accessor(index, _ATTRIBUTES[name])
              for name, index in attributes.items() if name in _ATTRIBUTES}
    counts = {len(v) for v in values.values()}
    if len(counts) != 1:
        raise ValueError(f"{EXTENSION}'s accessors differ in count ({', '.join(map(str, sorted(counts)))})")
    count = counts.pop()
    matrices = np.tile(np.eye(4), (count, 1, 1))
    if "SCALE" in values:
        matrices[:, :3, :3] *= values["SCALE"][:, None, :]
    if "ROTATION" in values:
        rotations = np.stack([trimesh.transformations.quaternion_matrix(q[[3, 0, 1, 2]]) for q in values["ROTATION"]])
        matrices = rotations @ matrices
    if "TRANSLATION" in values:
        matrices[:, :3, 3] += values["TRANSLATION"]
    return matrices


def instancing_by_node(scene: trimesh.Scene) -> dict[str, dict]:
    """The extension's JSON of each graph node that carries it. trimesh keeps a glTF node's
    extensions on the graph edge into it, and on those into its primitives' frames."""
    found: dict[str, dict] = {}
    for (_, child), data in scene.graph.transforms.edge_data.items():
        extensions = (data.get("metadata") or {}).get("gltf_extensions")
        if isinstance(extensions, dict) and isinstance(extensions.get(EXTENSION), dict):
            found[child] = extensions[EXTENSION]
    return found
