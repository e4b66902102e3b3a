"""MagicaVoxel ``.vox`` files (``../shared/realdata/spec``): read versions 150 and 200 with
the scene graph (nTRN / nGRP / nSHP: every model placed by its transforms, several models
unioned), the palette or the default one; write one model per file, or a grid wider than a
model's 256 voxels as tiles placed in one scene.

MagicaVoxel has no unit, so a grid's voxel size is lost in a .vox unless recorded: ``write_vox``
records it under ``PITCH_KEY`` in the root node's attributes (editors keep or drop unknown
keys; none reads them), and ``VoxFile.pitch_m`` gives it back, so a detailed design keeps
its scale through a .vox. It also places the models from the design cube's floor centre
(``PLACED_KEY``), so a design comes back where it stood, and stands on MagicaVoxel's ground.
Files from elsewhere have neither.

Written by hand: no maintained Python library reads the scene-graph chunks. Hostile input
is refused with one line naming the file: a truncated chunk, a chunk running past its
parent, more than ``MAX_MODELS`` models, a model over 256 on an axis or with more voxels
than its box holds, a scene graph with a cycle or a missing node. Memory stays bounded by
the file size and those limits.

Axes: .vox stores (x, y, z) with z up, as we do; grids here are indexed [z, y, x].
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from archcomplete.errors import InputError, OptionError
from archcomplete.files import read_bytes_bounded, write_bytes_atomic
from archcomplete.formats.common import occupancy_box

MAX_FILE_BYTES = 256 << 20
MAX_MODELS = 4096
MAX_SIZE = 256
MAX_NODES = 1 << 16
MAX_EXTENT = 2048          # the union of placed models, per axis
PITCH_KEY = "_archcomplete_pitch_m"   # the voxel size (m) of the grid a file was written from
# "1": the scene's origin is the design cube's floor centre, so where the models stand is where
# the design stood in its grid (a file from elsewhere is centred, as every design is)
PLACED_KEY = "_archcomplete_floor_centre"


def _default_palette() -> np.ndarray:
    """The spec's default palette, (256, 4) RGBA by colour index (index 0 unused): the
    6 x 6 x 6 colour cube without black, then red, green, blue and grey ramps."""
    steps = (0xFF, 0xCC, 0x99, 0x66, 0x33, 0x00)
    words = [0]
    for r in steps:
        for g in steps:
            for b in steps:
                if r or g or b:
                    words.append(0xFF000000 | b << 16 | g << 8 | r)
    ramp = (0xEE, 0xDD, 0xBB, 0xAA, 0x88, 0x77, 0x55, 0x44, 0x22, 0x11)
    for shift in (0, 8, 16):
        words += [0xFF000000 | v << shift for v in ramp]
    words += [0xFF000000 | v << 16 | v << 8 | v for v in ramp]
    return np.array(words, dtype="<u4").view(np.uint8).reshape(256, 4).copy()


DEFAULT_PALETTE = _default_palette()


@dataclass
class VoxModel:
    size: tuple[int, int, int]            # x, y, z
    xyzi: np.ndarray                      # (n, 4) uint8: x, y, z, colour index


@dataclass
class VoxFile:
    version: int
    models: list[VoxModel]
    palette: np.ndarray                   # (256, 4) RGBA by colour index
    placements: list[tuple[int, np.ndarray, np.ndarray]] = field(default_factory=list)  # (model, R 3x3, t)
    pitch_m: float | None = None          # the voxel size written under PITCH_KEY, if any
    placed: bool = False                  # PLACED_KEY: world (0, 0, 0) is the design cube's floor centre
    hidden: int = 0                       # transforms left out: hidden in MagicaVoxel, or on a hidden layer


class _Reader:
    def __init__(self, data: bytes, path: Path):
        self.data, self.path, self.pos = data, path, 0

    def fail(self, reason: str):
        raise InputError(self.path, reason)

    def take(self, n: int, end: int | None = None) -> bytes:
        end = len(self.data) if end is None else end
        if n < 0 or self.pos + n > end:
            self.fail(f"truncated at byte {self.pos} (needs {n} more)")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def i32(self, end: int | None = None) -> int:
        return struct.unpack("<i", self.take(4, end))[0]

    def string(self, end: int) -> str:
        n = self.i32(end)
        if n > 1 << 16:
            self.fail(f"a string of {n} bytes at byte {self.pos}")
        return self.take(n, end).decode("utf-8", "replace")

    def dict(self, end: int) -> dict[str, str]:
        n = self.i32(end)
        if not 0 <= n <= 1024:
            self.fail(f"a dictionary of {n} entries at byte {self.pos}")
        return {self.string(end): self.string(end) for _ in range(n)}


def read_vox(path: str | Path) -> VoxFile:  # noqa: C901  (one guarded branch per chunk kind, each refusing bad input)
    path = Path(path)
    data = read_bytes_bounded(path, MAX_FILE_BYTES, ".vox")
    r = _Reader(data, path)
    if r.take(4) != b"VOX ":
        r.fail("not a MagicaVoxel file (no 'VOX ' magic)")
    version = r.i32()
    if version not in (150, 200):
        r.fail(f"version {version} (150 and 200 are read)")
    if r.take(4) != b"MAIN":
        r.fail("no MAIN chunk")
    content, children = r.i32(), r.i32()
    if content < 0 or children < 0 or r.pos + content + children > len(data):
        r.fail("the MAIN chunk is longer than the file (truncated)")
    r.pos += content
    end = r.pos + children
    models: list[VoxModel] = []
    palette = None
    nodes: dict[int, tuple] = {}
    root_attrs: dict[str, str] = {}
    hidden_layers: set[int] = set()
    pending_size = None
    while r.pos < end:
        cid = r.take(4, end)
        n, m = r.i32(end), r.i32(end)
        if n < 0 or m < 0 or r.pos + n + m > end:
            r.fail(f"chunk {cid.decode('latin-1')!r} at byte {r.pos - 12} runs past its parent (truncated?)")
        body_end = r.pos + n
        if cid == b"SIZE":
            sx, sy, sz = (r.i32(body_end) for _ in range(3))
            if not all(1 <= s <= MAX_SIZE for s in (sx, sy, sz)):
                # Goxel 0.11 saves a scene wider than 256 as one such model, its voxels'
                # coordinates (bytes) wrapped: the file is damaged (its own .gox keeps the scene)
                r.fail(f"model size {sx} x {sy} x {sz} (each axis must be 1-{MAX_SIZE}: a voxel's coordinates are "
                       "bytes; save a larger scene as .gox, or in models of at most 256)")
            pending_size = (sx, sy, sz)
        elif cid == b"XYZI":
            if pending_size is None:
                r.fail("an XYZI chunk without a SIZE chunk before it")
            count = r.i32(body_end)
            if count < 0 or count > np.prod(pending_size) or 4 + 4 * count > n:
                r.fail(f"{count} voxels do not fit a {pending_size} model in a {n}-byte chunk")
            xyzi = np.frombuffer(r.take(4 * count, body_end), np.uint8).reshape(-1, 4).copy()
            if len(xyzi) and (xyzi[:, :3] >= np.array(pending_size)).any():
                r.fail(f"voxels outside their {pending_size} model")
            models.append(VoxModel(pending_size, xyzi))
            pending_size = None
            if len(models) > MAX_MODELS:
                r.fail(f"more than {MAX_MODELS} models")
        elif cid == b"LAYR":
            lid = r.i32(body_end)
            if r.dict(body_end).get("_hidden") == "1":
                hidden_layers.add(lid)
        elif cid == b"RGBA":
            if n < 1024:
                r.fail(f"an RGBA chunk of {n} bytes (1024 expected)")
            rgba = np.frombuffer(r.take(1024, body_end), np.uint8).reshape(256, 4)
            palette = np.zeros((256, 4), np.uint8)
            palette[1:] = rgba[:255]          # chunk entry i is colour index i + 1
        elif cid in (b"nTRN", b"nGRP", b"nSHP"):
            if len(nodes) >= MAX_NODES:
                r.fail(f"more than {MAX_NODES} scene-graph nodes")
            nid = r.i32(body_end)
            node_attrs = r.dict(body_end)
            if nid == 0:
                root_attrs = node_attrs
            if cid == b"nTRN":
                child = r.i32(body_end)
                r.i32(body_end)                    # reserved id
                layer = r.i32(body_end)
                frames = r.i32(body_end)
                if not 1 <= frames <= 1 << 12:
                    r.fail(f"transform node {nid} with {frames} frames")
                attrs = r.dict(body_end)          # frame 0 places the model; later frames animate
                for _ in range(frames - 1):
                    r.dict(body_end)
                nodes[nid] = ("T", child, _rotation(attrs.get("_r"), r), _translation(attrs.get("_t"), r),
                              node_attrs.get("_hidden") == "1", layer)
            elif cid == b"nGRP":
                count = r.i32(body_end)
                if not 0 <= count <= MAX_NODES:
                    r.fail(f"group node {nid} with {count} children")
                nodes[nid] = ("G", [r.i32(body_end) for _ in range(count)])
            else:
                count = r.i32(body_end)
                if not 1 <= count <= MAX_MODELS:
                    r.fail(f"shape node {nid} with {count} models")
                ids = []
                for _ in range(count):
                    ids.append(r.i32(body_end))
                    r.dict(body_end)
                nodes[nid] = ("S", ids)
        r.pos = body_end + m                       # skip children and unknown chunks
    if pending_size is not None:
        r.fail("a SIZE chunk without its XYZI chunk")
    if not models:
        r.fail("no models")
    vf = VoxFile(version, models, DEFAULT_PALETTE.copy() if palette is None else palette,
                 pitch_m=_pitch(root_attrs.get(PITCH_KEY)), placed=root_attrs.get(PLACED_KEY) == "1")
    if nodes:
        vf.placements, vf.hidden = _place(nodes, models, r, hidden_layers)
    else:
        vf.placements = [(i, np.eye(3, dtype=int), np.zeros(3, int)) for i in range(len(models))]
    return vf


def _pitch(text: str | None) -> float | None:
    """The recorded voxel size; a value that is not a positive number counts as none (it is a
    hint beside the model, not the model)."""
    try:
        v = float(text) if text is not None else None
    except ValueError:
        return None
    return v if v is not None and np.isfinite(v) and v > 0 else None


def _rotation(code: str | None, r: _Reader) -> np.ndarray:
    """The spec's ROTATION byte as a 3x3 signed permutation matrix (row-major)."""
    if code is None:
        return np.eye(3, dtype=int)
    try:
        b = int(code)
    except ValueError:
        r.fail(f"rotation {code!r} is not an integer")
    i0, i1 = b & 3, (b >> 2) & 3
    if i0 > 2 or i1 > 2 or i0 == i1:
        r.fail(f"rotation byte {b} is not a permutation")
    i2 = 3 - i0 - i1
    R = np.zeros((3, 3), int)
    for row, (col, bit) in enumerate(((i0, 4), (i1, 5), (i2, 6))):
        R[row, col] = -1 if b >> bit & 1 else 1
    return R


def _translation(text: str | None, r: _Reader) -> np.ndarray:
    if text is None:
        return np.zeros(3, int)
    try:
        t = np.array([int(v) for v in text.split()], int)
    except ValueError:
        r.fail(f"translation {text!r} is not three integers")
    if t.shape != (3,) or np.abs(t).max() > 1 << 20:
        r.fail(f"translation {text!r} is not three integers of sensible size")
    return t


def _place(nodes: dict, models: list[VoxModel], r: _Reader,
           hidden_layers: set[int]) -> tuple[list[tuple[int, np.ndarray, np.ndarray]], int]:
    """Walk the scene graph from node 0 composing transforms; (model, R, t) per shape shown.
    A transform hidden in MagicaVoxel (``_hidden``, or on a hidden layer) is left out with
    what it holds, as the editor's own exports leave it (a reference or a sketch); the
    second value counts them."""
    out = []
    hidden_count = visits = 0
    stack = [(0, np.eye(3, dtype=int), np.zeros(3, int), frozenset())]
    while stack:
        nid, R, t, seen = stack.pop()
        visits += 1
        if visits > MAX_NODES:   # a tree visits each node once; groups sharing groups double with each level
            r.fail(f"the scene graph reaches more than {MAX_NODES} nodes (groups that share their children)")
        if nid in seen:
            r.fail(f"the scene graph has a cycle through node {nid}")
        if nid not in nodes:
            r.fail(f"the scene graph refers to a missing node {nid}")
        node, seen = nodes[nid], seen | {nid}
        if node[0] == "T":
            _, child, Rn, tn, hidden, layer = node
            if hidden or layer in hidden_layers:
                hidden_count += 1
            else:
                stack.append((child, R @ Rn, R @ tn + t, seen))
        elif node[0] == "G":
            stack += [(c, R, t, seen) for c in node[1]]
        else:
            for mid in node[1]:
                if not 0 <= mid < len(models):
                    r.fail(f"shape node {nid} refers to model {mid}; the file has {len(models)}")
                out.append((mid, R, t))
        if len(out) > MAX_MODELS:
            r.fail(f"more than {MAX_MODELS} placed models")
    return out, hidden_count


def placed_voxels(vf: VoxFile) -> tuple[np.ndarray, np.ndarray]:
    """(world x, y, z (n, 3) int, colour index (n,)) of every placed voxel. As MagicaVoxel
    does, a model's voxel v lands at R (v - floor(size / 2)) + t."""
    pts, cols = [], []
    for mid, R, t in vf.placements:
        m = vf.models[mid]
        centre = np.array(m.size) // 2
        v = m.xyzi[:, :3].astype(np.int64) - centre
        pts.append(v @ R.T + t)
        cols.append(m.xyzi[:, 3])
    if not pts:
        return np.zeros((0, 3), np.int64), np.zeros(0, np.uint8)
    return np.concatenate(pts), np.concatenate(cols)


def vox_occupancy(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(occupancy [z, y, x] bool of the union's bounding box, its min corner x, y, z)."""
    occ, corner, _, _ = vox_design(path)
    return occ, corner


def vox_design(path: str | Path) -> tuple[np.ndarray, np.ndarray, float | None, bool]:
    """``vox_occupancy``, the voxel size the file records (None for most files), and whether
    its world origin is the design cube's floor centre (``PLACED_KEY``)."""
    vf = read_vox(path)
    if not vf.placements and vf.hidden:
        raise InputError(path, f"every model ({len(vf.models)}) is hidden; show the ones that make the design")
    pts, _ = placed_voxels(vf)
    occ, corner = occupancy_box(pts, path, "placed models", MAX_EXTENT)
    return occ, corner, vf.pitch_m, vf.placed


def write_vox(occ: np.ndarray, path: str | Path, colour_index: int = 121, pitch_m: float | None = None,
              corner_xyz: tuple[int, int, int] | None = None) -> Path:
    """``occ`` ([z, y, x]) as a .vox with the default palette stored, atomically: one model
    when each axis is at most 256, as MagicaVoxel's models are; a larger grid (a 512^3 design
    wider than 24 m) as tiles of at most 256 per axis, each a model its scene-graph transform
    puts in place, which MagicaVoxel shows as one scene and ``read_vox`` unions back.
    ``pitch_m`` is recorded in the root node's attributes for ``read_vox`` to give back.
    ``corner_xyz``: where ``occ``'s first voxel stands, in voxels from the design cube's floor
    centre; the models are put there and ``PLACED_KEY`` says so. Without it they are placed
    about ``occ``'s centre, so a one-model file needs no translation."""
    occ = np.asarray(occ, bool)
    if occ.ndim != 3 or min(occ.shape) < 1 or max(occ.shape) > MAX_EXTENT:
        raise OptionError(f"a .vox scene spans 1 to {MAX_EXTENT} voxels per axis here, got {occ.shape}")
    if not 1 <= colour_index <= 255:
        raise OptionError("colour_index must lie in 1-255")
    if pitch_m is not None and not (np.isfinite(pitch_m) and pitch_m > 0):
        raise OptionError(f"pitch_m must be a positive number of metres, got {pitch_m}")
    tiles = [(corner, tile) for corner, tile in _tiles(occ) if tile.any()] or [((0, 0, 0), occ)]
    models = b""
    for _, tile in tiles:
        zyx = np.argwhere(tile)
        xyzi = np.concatenate([zyx[:, ::-1], np.full((len(zyx), 1), colour_index)], axis=1).astype(np.uint8)
        sz, sy, sx = tile.shape
        models += _chunk(b"SIZE", struct.pack("<iii", sx, sy, sz)) + \
            _chunk(b"XYZI", struct.pack("<i", len(xyzi)) + xyzi.tobytes())
    root = {PITCH_KEY: repr(float(pitch_m))} if pitch_m is not None else {}
    if corner_xyz is not None:
        root[PLACED_KEY] = "1"
    if len(tiles) > 1 or root:
        centre = -np.array(corner_xyz, int) if corner_xyz is not None else np.array(occ.shape[::-1]) // 2
        # MagicaVoxel puts a model's voxel v at v - floor(size / 2) + t (x, y, z)
        shifts = [np.array(c[::-1]) + np.array(t.shape[::-1]) // 2 - centre for c, t in tiles]
        models += _scene_graph(root, [(int(x), int(y), int(z)) for x, y, z in shifts])
    palette = DEFAULT_PALETTE[1:].tobytes() + b"\x00\x00\x00\x00"   # chunk entry i = colour index i + 1
    data = b"VOX " + struct.pack("<i", 150) + _chunk(b"MAIN", b"", models + _chunk(b"RGBA", palette))
    return write_bytes_atomic(path, data)


def _tiles(occ: np.ndarray):
    """(corner [z, y, x], block) of the grid cut into blocks of at most MAX_SIZE per axis,
    as even as the size allows."""
    steps = [-(-size // -(-size // MAX_SIZE)) for size in occ.shape]
    for z in range(0, occ.shape[0], steps[0]):
        for y in range(0, occ.shape[1], steps[1]):
            for x in range(0, occ.shape[2], steps[2]):
                yield (z, y, x), occ[z:z + steps[0], y:y + steps[1], x:x + steps[2]]


def _chunk(cid: bytes, content: bytes, children: bytes = b"") -> bytes:
    return cid + struct.pack("<ii", len(content), len(children)) + content + children


def _scene_graph(root_attrs: dict[str, str], shifts: list[tuple[int, int, int]]) -> bytes:
    """nTRN 0 -> nGRP 1 -> (nTRN 2k+2 -> nSHP 2k+3 -> model k) per model, model k moved by
    ``shifts[k]`` (x, y, z voxels; none when zero), no rotation: the form MagicaVoxel writes."""
    def string(text: str) -> bytes:
        raw = text.encode()
        return struct.pack("<i", len(raw)) + raw

    def attrs(d: dict[str, str]) -> bytes:
        return struct.pack("<i", len(d)) + b"".join(string(k) + string(v) for k, v in d.items())

    def transform(nid: int, child: int, layer: int, node_attrs: dict[str, str], frame: dict[str, str]) -> bytes:
        # child, reserved (-1), layer, one frame (its attributes: the translation, if any)
        return _chunk(b"nTRN", struct.pack("<i", nid) + attrs(node_attrs) + struct.pack("<iiii", child, -1, layer, 1)
                      + attrs(frame))

    children = [2 * k + 2 for k in range(len(shifts))]
    out = transform(0, 1, -1, root_attrs, {})
    out += _chunk(b"nGRP", struct.pack("<i", 1) + attrs({}) + struct.pack("<i", len(children))
                  + struct.pack(f"<{len(children)}i", *children))
    for k, shift in enumerate(shifts):
        frame = {"_t": " ".join(map(str, shift))} if any(shift) else {}
        out += transform(2 * k + 2, 2 * k + 3, 0, {}, frame)
        out += _chunk(b"nSHP", struct.pack("<i", 2 * k + 3) + attrs({}) + struct.pack("<ii", 1, k) + attrs({}))
    return out
