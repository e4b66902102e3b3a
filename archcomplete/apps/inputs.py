"""One way in for every command that takes "a voxel grid": an npz grid, a house of a dataset
store (``STORE.zarr#N``, N the house row), a detail result (OUT.zarr), a MagicaVoxel or
Goxel model, or a house file (mesh or IFC) voxelised on the fly. Each refuses bad input with one line naming the file and the reason."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from archcomplete.design_space import RESOLUTIONS, pitch_m, smallest_resolution_holding
from archcomplete.errors import InputError, first_line, parse_json
from archcomplete.files import store_row
from archcomplete.geometry.voxelize import VoxelGrid

# geometry.ingest.SUPPORTED_SUFFIXES, spelt out so that this module does not import trimesh
# (a test holds the two equal)
HOUSE_SUFFIXES = {".obj", ".glb", ".gltf", ".ply", ".stl", ".off", ".dae", ".ifc", ".ifczip"}
VOXEL_SUFFIXES = {".vox", ".gox", ".binvox"}


def load_voxel_input(spec: str | Path, resolution: int | None = 64, ingest=None, also: str = "",
                     finer: bool = False, say=None) -> VoxelGrid:
    """The grid ``spec`` names; house files are voxelised at ``resolution`` (None: the grid a
    file archcomplete wrote records, else 64), and
    .vox / .gox models placed in a ``resolution`` grid (None: the smallest of 64, 128, 256
    and 512 that holds them, so every model voxel stays one grid voxel). ``also`` names what
    else the caller reads, for the refusal of an unsupported suffix; ``finer``: a .vox that
    records a finer grid than ``resolution`` comes in that grid (to be pooled), not refused;
    ``say(line)``, where given, is told the size a model that records no voxel size was read at."""
    row = store_row(spec)
    if row is not None:
        return store_house(*row)
    path = Path(str(spec))
    suffix = path.suffix.lower()
    if path.is_dir() and suffix == ".zarr":

        from archcomplete.store.detail import DETAIL_SCHEMA, read_detail
        from archcomplete.store.layout import SCHEMA_NAME

        try:
            name = parse_json((path / "zarr.json").read_text()).get("attributes", {}).get("schema_name")
        except FileNotFoundError:
            raise InputError(path, "not a Zarr store (no zarr.json)") from None
        except (OSError, ValueError, AttributeError) as exc:
            raise InputError(path, f"not a readable Zarr store (its zarr.json: {exc.__class__.__name__}: {first_line(exc)})") from None
        if name == DETAIL_SCHEMA:
            return read_detail(path)
        if name == SCHEMA_NAME:
            raise InputError(path, "a dataset store: name one house as STORE.zarr#N")
        raise InputError(path, f"neither a detailed grid nor a dataset store (schema_name {name!r})")
    if suffix == ".npz":
        from archcomplete.voxels.npz import load_grid

        return load_grid(path)
    if suffix in VOXEL_SUFFIXES:
        return voxel_file(path, resolution, finer, say)
    if suffix in HOUSE_SUFFIXES:
        from archcomplete.geometry.ingest import load_house
        from archcomplete.geometry.voxelize import voxelize_house

        house = load_house(path, ingest)
        resolution = resolution or _recorded_design_resolution(house.design_frame) or 64
        try:
            grid = voxelize_house(house, resolution)
        except ValueError as exc:   # e.g. every part dropped
            raise InputError(path, str(exc)) from None
        if grid.report.cropped:   # a cut building is not the design it names: detailed, completed, encoded as cut
            raise InputError(path, f"{grid.report.cropped_reason()}; archcomplete voxelize writes the cropped grid "
                                   "if that is what you want")
        return grid
    raise InputError(path, f"unsupported input {suffix or '(no suffix)'}: {also}an npz grid, a .vox, .gox or .binvox model, "
                           f"STORE.zarr#N, or a house file ({', '.join(sorted(HOUSE_SUFFIXES))})")


def voxel_file(path: str | Path, resolution: int | None = 64, finer: bool = False, say=None) -> VoxelGrid:
    """A MagicaVoxel or Goxel model as a design: one file voxel = one grid voxel (at 64^3,
    0.75 m), placed as every design is (centred in x and y, resting on the floor). A .vox
    written here records its grid's voxel size: that grid is the default, and another one
    is refused (reading it at another size would scale the house). It also records where
    the design stood in its grid, and is put back there while it fits: re-centred, a design
    moved by a few voxels, and at 64^3 onto other tokens. A model that records no voxel size
    (a .gox, a .binvox, a .vox drawn elsewhere) is read at the grid's voxel size, and ``say`` is
    told the size in metres that gives it: a model drawn at other voxels would otherwise come
    out another size without a word."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".vox":
        from archcomplete.formats.vox import vox_design

        occ, corner, pitch, placed = vox_design(path)
        recorded = _recorded_resolution(pitch)
        if finer and recorded is not None and resolution is not None and recorded > resolution:
            resolution = recorded     # a detail written as .vox, for design_grid to pool
        if recorded is not None and resolution not in (None, recorded):
            raise InputError(path, f"its voxels are {pitch:g} m (written from a {recorded}^3 grid); this takes a "
                                   f"{resolution}^3 grid of {pitch_m(resolution):g} m voxels")
        size = resolution or recorded or smallest_resolution_holding(max(occ.shape))
        if placed and recorded == size:
            at = np.array([corner[2], corner[1] + size // 2, corner[0] + size // 2])   # [z, y, x] in the grid
            if (at >= 0).all() and (at + occ.shape <= size).all():
                grid = np.zeros((size,) * 3, bool)
                grid[at[0]:at[0] + occ.shape[0], at[1]:at[1] + occ.shape[1], at[2]:at[2] + occ.shape[2]] = occ
                return VoxelGrid.design(grid)
        return _read_at_grid_voxels(occ, size, path, resolution, say if recorded is None else None)
    if suffix == ".gox":
        from archcomplete.formats.gox import gox_occupancy as read
    else:
        from archcomplete.formats.binvox import read_binvox

        def read(p):
            occ = read_binvox(p)
            nz = np.argwhere(occ)
            if not len(nz):
                raise InputError(p, "the file holds no voxels")
            lo, hi = nz.min(axis=0), nz.max(axis=0) + 1
            return occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], lo[::-1]
    occ, _ = read(path)
    size = resolution or smallest_resolution_holding(max(occ.shape))
    return _read_at_grid_voxels(occ, size, path, resolution, say)


def _read_at_grid_voxels(occ: np.ndarray, size: int, path: Path, asked: int | None, say) -> VoxelGrid:
    """A model placed one model voxel to one ``size``^3 grid voxel, and ``say`` (given for a
    model that records no voxel size) told the size that gives it."""
    grid = VoxelGrid.design(_placed_model(occ, size, path, asked))
    if say is not None and occ.any():
        dz, dy, dx = occ.shape
        p = pitch_m(size)
        finer = (f"; archcomplete convert {path.name} --resolution N --out MODEL.npz reads it at the finer voxels "
                 f"of an N^3 grid") if size < RESOLUTIONS[-1] else ""
        say(f"{path.name}: its {dx} x {dy} x {dz} voxels are read as {p:g} m each, {dx * p:g} x {dy * p:g} x "
            f"{dz * p:g} m (the file records no voxel size{finer})")
    return grid


def _placed_model(occ: np.ndarray, size: int, path: Path, asked: int | None) -> np.ndarray:
    """``place_on_floor``, saying how to read a model drawn at finer voxels than the grid's."""
    if asked is not None and asked < RESOLUTIONS[-1] and max(occ.shape) > asked:
        dz, dy, dx = occ.shape
        raise InputError(path, f"a {dx} x {dy} x {dz} model does not fit the {asked}^3 design space ({asked} voxels "
                               f"of {pitch_m(asked):g} m a side); drawn at finer voxels, it reads with archcomplete "
                               f"convert {path.name} --resolution N --out MODEL.npz (N = 128, 256 or 512: voxels of "
                               f"{pitch_m(128):g}, {pitch_m(256):g} or {pitch_m(512):g} m)")
    return place_on_floor(occ, size, path)


def design_grid(spec: str | Path, say=None, also: str = "", ingest=None) -> VoxelGrid:
    """A 64^3 design from any voxel input, as the VQGAN and the applications take it. A finer
    grid of the design cube (128^3 to 512^3: a detailed design, as .zarr, .npz or a .vox that
    records its grid, or a model converted at its own voxel size) is OR-pooled to 64^3, as the
    dataset's coarse levels are made from its fine ones, and ``say`` is told so; a detailed
    design pools back to the design it came from wherever its levels kept a fine voxel of each
    coarse one. ``also`` and ``ingest`` (how a house file is read): as for ``load_voxel_input``."""
    grid = load_voxel_input(spec, 64, ingest, also=also, finer=True, say=say)
    if grid.resolution == 64:
        return grid
    if grid.resolution in RESOLUTIONS and grid.resolution > 64:
        factor = grid.resolution // 64
        if say is not None:
            say(f"{spec}: a {grid.resolution}^3 grid, OR-pooled to the 64^3 design (a voxel of 0.75 m is mass where "
                f"any of its {factor}^3 voxels is)")
        return grid.pooled(factor)
    raise InputError(spec, f"a {grid.resolution}^3 grid; designs are 64^3 (or a finer grid of the design cube: "
                           f"{', '.join(f'{r}^3' for r in RESOLUTIONS[1:])})")


def _recorded_design_resolution(frame) -> int | None:
    """The design-space grid a house file archcomplete wrote records (its ``DesignFrame``): a
    detail exported at 512^3 reads back at 512^3 unless another grid is asked for, as a .vox
    does. None: no record, or one of another cube."""
    if frame is None:
        return None
    recorded = _recorded_resolution(frame.pitch_m)
    return recorded if recorded == frame.resolution else None


def _recorded_resolution(pitch: float | None) -> int | None:
    """The design-space grid whose voxels are ``pitch`` metres (None: none recorded, or none is)."""
    if pitch is None:
        return None
    return next((r for r in RESOLUTIONS if abs(pitch_m(r) - pitch) < 1e-9), None)


def place_on_floor(occ: np.ndarray, resolution: int, path: str | Path) -> np.ndarray:
    """A model's voxels [z, y, x] in a ``resolution``^3 design grid as every design is placed:
    centred in x and y, resting on the floor."""
    dz, dy, dx = occ.shape
    if max(occ.shape) > resolution:
        raise InputError(path, f"a {dx} x {dy} x {dz} model does not fit the {resolution}^3 design space")
    grid = np.zeros((resolution,) * 3, bool)
    y0, x0 = (resolution - dy) // 2, (resolution - dx) // 2
    grid[:dz, y0:y0 + dy, x0:x0 + dx] = occ
    return grid


def resample_any(occ: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """``occ`` [z, y, x] resampled to ``shape`` over the same extent: a cell is mass when any
    source cell it overlaps is (thin lines survive coarsening, and refining repeats cells)."""
    out = np.asarray(occ, bool)
    for axis, n in enumerate(shape):
        m = out.shape[axis]
        if m == n:
            continue
        lo = np.floor(np.arange(n) * m / n).astype(int)
        hi = np.maximum(lo + 1, np.ceil((np.arange(n) + 1) * m / n).astype(int))
        csum = np.concatenate([np.zeros_like(out.take([0], axis=axis), dtype=np.int64),
                               np.cumsum(out, axis=axis, dtype=np.int64)], axis=axis)
        out = (csum.take(hi, axis=axis) - csum.take(lo, axis=axis)) > 0
    return out


def store_house(store: str | Path, row: str | int) -> VoxelGrid:
    """House ``row`` of a dataset store as a 64^3 grid at the design cube's frame."""
    from archcomplete.store.zarr_store import decoding, incomplete_build, open_root, shard_plan

    root = open_root(store)
    name = f"{store}#{row}"
    try:
        i = int(row)
    except ValueError:
        raise InputError(name, "the house row after '#' must be an integer") from None
    n = root["houses"].shape[0]
    if not 0 <= i < n:
        raise InputError(name, f"no house {i}: the store holds {n}")
    if (unfinished := incomplete_build(store, root)) is not None and i // shard_plan(root)[1] in unfinished[1]:
        raise InputError(name, f"house {i} is not built yet (its shard is not marked complete): {unfinished[0]}")
    if not bool(root["house_valid"][i]):
        raise InputError(name, "that house failed to build (house_valid is false)")
    with decoding(store, f"house row {i}"):
        occ = np.asarray(root["houses"][i], dtype=bool)
    if not occ.any():   # a valid house has mass: its chunk is missing (Zarr reads it as void)
        raise InputError(name, "a valid house without mass: its stored data is missing (a store copied in part?); "
                               "run archcomplete validate on the store")
    # as modelled: the cube in the source's frame; augmented: the design cube's own frame
    origin = np.asarray(root["house_origin_m"][i], float) if int(root["house_aug_id"][i]) == 0 else np.zeros(3)
    return VoxelGrid.design(occ, origin)
