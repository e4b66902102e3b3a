"""The voxel-grid npz file (schema ``storage_schemas/voxel_grid_npz.v1.json``).

Arrays: ``occ`` bool [z, y, x] (cubic), ``origin_m`` float64 (3,) x, y, z of the grid's min
corner, ``pitch_m`` float64 scalar; optional ``source`` and ``source_sha256`` strings.
Written atomically (a temporary file renamed into place), so a failed write leaves nothing.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np

from archcomplete.errors import InputError, first_line
from archcomplete.files import replacing
from archcomplete.geometry.voxelize import VoxelGrid

MAX_RESOLUTION = 1024


def save_grid(grid: VoxelGrid, path: str | Path, source: str = "", source_sha256: str = "") -> Path:
    path = Path(path)
    with replacing(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, occ=np.ascontiguousarray(grid.occ, dtype=np.bool_),
                            origin_m=np.asarray(grid.origin_m, dtype=np.float64),
                            pitch_m=np.float64(grid.pitch_m),
                            source=np.str_(source), source_sha256=np.str_(source_sha256))
    return path


def load_grid(path: str | Path, cube: bool = True) -> VoxelGrid:
    """Read a voxel-grid npz, refusing anything that is not one with a one-line reason. With
    ``cube`` off any [z, y, x] box is read (a plan drawn flat, for ``plan``)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a directory, expected a voxel-grid .npz")
    if not path.exists():
        raise InputError(path, "no such file")
    if not zipfile.is_zipfile(path):
        raise InputError(path, "not a readable npz (not a zip archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = {"occ", "origin_m", "pitch_m"} - set(z.files)
            if missing:
                raise InputError(path, f"not a voxel grid: missing {', '.join(sorted(missing))}")
            shapes = describe_npz(path)     # the headers, read before any array: bounded memory
            shape = tuple(shapes["occ"]["shape"])
            if math.prod(shape) > MAX_RESOLUTION ** 3:
                raise InputError(path, f"occ of shape {shape} is larger than {MAX_RESOLUTION}^3")
            for name, want in (("origin_m", [3]), ("pitch_m", [])):
                if shapes[name]["shape"] != want:
                    raise InputError(path, f"{name} must have shape {tuple(want)}, not {tuple(shapes[name]['shape'])}")
            occ, origin, pitch = z["occ"], z["origin_m"], z["pitch_m"]
    except InputError:
        raise
    except Exception as exc:   # a damaged member fails in zlib, zipfile or NumPy's header parser
        raise InputError(path, f"not a readable npz ({exc.__class__.__name__}: {first_line(exc)})") from None
    if occ.dtype != np.bool_:
        raise InputError(path, f"occ must be bool, not {occ.dtype}")
    if occ.ndim != 3 or min(occ.shape) < 1 or (cube and len(set(occ.shape)) != 1):
        raise InputError(path, f"occ must be {'a cube' if cube else 'a box'} [z, y, x], not shape {occ.shape}")
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise InputError(path, "origin_m must be 3 finite numbers")
    if pitch.shape != () or not np.isfinite(pitch) or float(pitch) <= 0:
        raise InputError(path, "pitch_m must be a positive number")
    return VoxelGrid(occ, origin.astype(np.float64), float(pitch))


SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "voxel_grid_npz.v1.json"   # storage_schemas/ links here


def describe_npz(path: str | Path) -> dict:
    """{member: {"dtype", "shape"}} of an npz, read from the headers only; the object that
    ``storage_schemas/voxel_grid_npz.v1.json`` validates."""
    out = {}
    with zipfile.ZipFile(path) as zf:
        for name in zf.namelist():
            with zf.open(name) as fh:
                major, _ = np.lib.format.read_magic(fh)
                read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
                shape, _, dtype = read(fh)
            kind = "str" if dtype.kind == "U" else str(dtype)
            out[name.removesuffix(".npy")] = {"dtype": kind, "shape": list(shape)}
    return out
