"""Goxel ``.gox`` (version 2) files, read only (layout: ``../shared/realdata/spec/GOX-format-notes.md``):
every visible layer's BL16 blocks placed at their LAYR positions, unioned (a hidden layer is
left out, as Goxel's own exports leave it). Procedural layers (a
``shape`` and no blocks) are rasterised as Goxel does for its sphere, cube and cylinder
(the unit shape through the layer's matrix, a voxel kept when its centre is inside: this
reproduces Goxel's own .vox export of the same file exactly); other shapes are reported
as unsupported rather than read as empty.

A block may sit at any integer position (not only at multiples of 16: real Goxel files place
them elsewhere). Hostile input is refused with one line: truncated chunks, a block that is not
a 64 x 64 PNG, a layer referring to a block that does not exist, absurd counts or coordinates.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from archcomplete.errors import InputError
from archcomplete.files import read_bytes_bounded
from archcomplete.formats.common import occupancy_box

MAX_FILE_BYTES = 256 << 20
MAX_BLOCKS = 1 << 16
MAX_EXTENT = 2048
MAX_POSITION = 1 << 20     # |coordinate| of a block's corner


@dataclass
class GoxLayer:
    name: str
    blocks: list[tuple[int, int, int, int]]   # (block index, x, y, z)
    shape: str | None                          # procedural layers: "sphere", "cube", ...
    matrix: np.ndarray | None = None           # 4 x 4, column vectors: world = M @ (x, y, z, 1)
    visible: bool = True                       # Goxel's eye button: a hidden layer is not exported


def _dict(data: bytes, path: Path) -> dict[str, bytes]:
    out, pos = {}, 0
    while pos + 4 <= len(data):
        (klen,) = struct.unpack_from("<i", data, pos)
        pos += 4
        if klen == 0:
            break
        if klen < 0 or pos + klen + 4 > len(data):
            raise InputError(path, "a truncated dictionary in a LAYR chunk")
        key = data[pos:pos + klen].decode("latin-1")
        pos += klen
        (vlen,) = struct.unpack_from("<i", data, pos)
        pos += 4
        if vlen < 0 or pos + vlen > len(data):
            raise InputError(path, f"a truncated dictionary value {key!r}")
        out[key] = data[pos:pos + vlen]
        pos += vlen
    return out


def read_gox(path: str | Path) -> tuple[list[np.ndarray], list[GoxLayer]]:  # noqa: C901  (one guarded branch per chunk kind, each refusing bad input)
    """(the BL16 blocks as (16, 16, 16) bool [z, y, x], the layers)."""
    from PIL import Image

    path = Path(path)
    data = read_bytes_bounded(path, MAX_FILE_BYTES, ".gox")
    if data[:4] != b"GOX ":
        raise InputError(path, "not a Goxel file (no 'GOX ' magic)")
    if len(data) < 8 or struct.unpack_from("<i", data, 4)[0] != 2:
        raise InputError(path, "only .gox version 2 is read")
    pos, blocks, layers = 8, [], []
    while pos < len(data):
        if pos + 8 > len(data):
            raise InputError(path, f"a truncated chunk header at byte {pos}")
        cid = data[pos:pos + 4]
        (n,) = struct.unpack_from("<i", data, pos + 4)
        body = pos + 8
        if n < 0 or body + n + 4 > len(data):
            raise InputError(path, f"chunk {cid.decode('latin-1')!r} at byte {pos} runs past the end (truncated)")
        chunk = data[body:body + n]
        if cid == b"BL16":
            if len(blocks) >= MAX_BLOCKS:
                raise InputError(path, f"more than {MAX_BLOCKS} blocks")
            try:
                img = Image.open(io.BytesIO(chunk))
                if img.size != (64, 64):
                    raise ValueError(f"a {img.size} image")
                rgba = np.asarray(img.convert("RGBA"))
            except Exception as exc:
                why = str(exc) if isinstance(exc, ValueError) else exc.__class__.__name__
                raise InputError(path, f"block {len(blocks)} is not a 64 x 64 PNG ({why})") from None
            blocks.append(rgba[..., 3].reshape(16, 16, 16) > 0)      # pixel z*256 + y*16 + x
        elif cid == b"LAYR":
            if n < 4:
                raise InputError(path, "a truncated LAYR chunk")
            (count,) = struct.unpack_from("<i", chunk, 0)
            if not 0 <= count <= MAX_BLOCKS or 4 + 20 * count > n:
                raise InputError(path, f"a layer of {count} blocks in a {n}-byte chunk")
            refs = [struct.unpack_from("<iiiii", chunk, 4 + 20 * i)[:4] for i in range(count)]
            meta = _dict(chunk[4 + 20 * count:], path)
            name = meta.get("name", b"").rstrip(b"\x00").decode("utf-8", "replace")
            shape = meta.get("shape")
            mat = None
            if len(meta.get("mat", b"")) == 64:
                mat = np.frombuffer(meta["mat"], "<f4").reshape(4, 4).T.astype(np.float64)
                if not np.isfinite(mat).all():
                    raise InputError(path, f"layer {name!r} has a non-finite matrix")
            visible = meta.get("visible", b"\x01")[:1] != b"\x00"
            layers.append(GoxLayer(name, refs, shape.rstrip(b"\x00").decode("latin-1") if shape else None, mat,
                                   visible))
        pos = body + n + 4                           # the CRC (0 in every real file) is not checked
    for layer in layers:
        for b, x, y, z in layer.blocks:
            if not 0 <= b < len(blocks):
                raise InputError(path, f"layer {layer.name!r} refers to block {b}; the file has {len(blocks)}")
            # any integer position (Goxel itself saves blocks at unaligned places such as
            # (0, -15, 0)); the union's extent is bounded by gox_occupancy
            if max(abs(x), abs(y), abs(z)) > MAX_POSITION:
                raise InputError(path, f"layer {layer.name!r} places a block at ({x}, {y}, {z}), beyond "
                                       f"±{MAX_POSITION} voxels")
    return blocks, layers


def gox_occupancy(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(occupancy [z, y, x] of the union's bounding box, its min corner x, y, z) of the
    visible layers: Goxel's own exports leave a hidden layer out (a reference or a sketch)."""
    blocks, layers = read_gox(path)
    if layers and not any(layer.visible for layer in layers):
        raise InputError(path, f"every layer ({len(layers)}) is hidden; show the ones that make the design")
    pts = []
    for layer in (layer for layer in layers if layer.visible):
        if layer.shape and not layer.blocks:
            if layer.shape not in SHAPES:
                raise InputError(path, f"layer {layer.name!r}: procedural {layer.shape!r} layers are not supported "
                                       f"(only {', '.join(SHAPES)}); export the model as .vox from Goxel")
            pts.append(_rasterise(layer, path))
        for b, x, y, z in layer.blocks:
            zyx = np.argwhere(blocks[b])
            pts.append(zyx[:, ::-1] + np.array([x, y, z]))
    pts = np.unique(np.concatenate(pts), axis=0) if pts else np.zeros((0, 3), int)
    return occupancy_box(pts, path, "layers", MAX_EXTENT)


SHAPES = ("sphere", "cube", "cylinder")


def _rasterise(layer: GoxLayer, path: Path) -> np.ndarray:
    """Voxels (n, 3) x, y, z whose centres lie in the layer's unit shape ([-1, 1]^3 frame)."""
    M = layer.matrix if layer.matrix is not None else np.eye(4)
    corners = np.array([[sx, sy, sz, 1.0] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) @ M.T
    lo, hi = np.floor(corners[:, :3].min(0)).astype(int), np.ceil(corners[:, :3].max(0)).astype(int)
    if (hi - lo > MAX_EXTENT).any():
        raise InputError(path, f"layer {layer.name!r}: its {layer.shape} spans {tuple(hi - lo)} voxels")
    try:
        inv = np.linalg.inv(M)
    except np.linalg.LinAlgError:
        raise InputError(path, f"layer {layer.name!r} has a singular matrix") from None
    axes = [np.arange(a, b) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    q = (np.c_[grid + 0.5, np.ones(len(grid))] @ inv.T)[:, :3]
    if layer.shape == "sphere":
        inside = (q ** 2).sum(1) <= 1
    elif layer.shape == "cube":
        inside = np.abs(q).max(1) <= 1
    else:   # cylinder along z
        inside = (q[:, 0] ** 2 + q[:, 1] ** 2 <= 1) & (np.abs(q[:, 2]) <= 1)
    return grid[inside]
