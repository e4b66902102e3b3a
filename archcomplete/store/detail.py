"""The detail store: one design detailed through stage 2 (up to 512^3), as OUT.zarr, a Zarr v3
group with a chunked bool array ``occupancy`` [z, y, x] and the detailing's provenance in its
attributes (schema ``archcomplete.detail`` v1, ``storage_schemas/detail.v1.json``), beside the
dataset store. A result can also be written as the voxel-grid npz. The grid is written slab by
slab and atomically: nothing is left half-written.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from archcomplete.errors import InputError, OptionError
from archcomplete.files import replacing_folder
from archcomplete.geometry.voxelize import VoxelGrid
from archcomplete.store.zarr_store import COMPRESSOR
from archcomplete.voxels.npz import save_grid

DETAIL_SCHEMA = "archcomplete.detail"
DETAIL_VERSION = 1
ZARR_CHUNK = 64
MAX_RESOLUTION = 1024


def check_detail_out(out: str | Path) -> Path:
    """Refuse an OUT.zarr whose place holds anything but an earlier detail result (or an empty
    folder): replacing it deletes the folder, and a slip of ``--out`` must not delete a
    dataset store or someone's files."""
    out = Path(out)
    if not out.is_dir() or not any(out.iterdir()):
        return out
    from archcomplete.store.zarr_store import root_attributes_raw

    attrs = root_attributes_raw(out)
    if attrs is None or attrs.get("schema_name") != DETAIL_SCHEMA:
        what = ("files that are not a Zarr store" if attrs is None
                else f"a Zarr store of another kind ({attrs.get('schema_name') or 'no schema_name'})")
        raise InputError(out, f"holds {what}; detail replaces only an earlier detail result: choose another "
                              "--out, or remove it yourself")
    return out


def write_detail(grid: VoxelGrid, out: str | Path, source: str, meta: dict) -> Path:
    """Write ``grid`` to OUT.npz (the voxel-grid npz) or OUT.zarr (a group with a chunked
    bool array ``occupancy`` [z, y, x]); atomically: nothing is left half-written. An OUT.zarr
    replaces only an earlier result (``check_detail_out``)."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix == ".npz":
        return save_grid(grid, out, source=source)
    if suffix != ".zarr":
        raise OptionError(f"--out must end in .npz or .zarr, got {out.name}")
    import zarr

    check_detail_out(out)
    with replacing_folder(out) as tmp:
        root = zarr.open_group(str(tmp), mode="w")
        R = grid.resolution
        arr = root.create_array("occupancy", shape=(R, R, R), chunks=(min(R, ZARR_CHUNK),) * 3, dtype="bool",
                                dimension_names=("z", "y", "x"), compressors=COMPRESSOR, fill_value=False)
        for z in range(0, R, ZARR_CHUNK):   # slab by slab: the encoder never sees the whole grid at once
            arr[z:z + ZARR_CHUNK] = grid.occ[z:z + ZARR_CHUNK]
        root.attrs.update({"schema_name": DETAIL_SCHEMA, "schema_version": DETAIL_VERSION,
                           "pitch_m": float(grid.pitch_m), "origin_m": [float(v) for v in grid.origin_m],
                           "units": "m", "axes": "z, y, x; z up", "source": source,
                           "mass_voxels": int(grid.occ.sum()), **json.loads(json.dumps(meta, default=str))})
    return out


def read_detail(path: str | Path) -> VoxelGrid:
    """A grid written by :func:`write_detail` as OUT.zarr, refusing anything else."""
    import zarr

    path = Path(path)
    try:
        root = zarr.open_group(str(path), mode="r")
        attrs = dict(root.attrs)
    except Exception as exc:
        raise InputError(path, f"not a Zarr group ({exc.__class__.__name__})") from None
    if attrs.get("schema_name") != DETAIL_SCHEMA:
        raise InputError(path, f"not an {DETAIL_SCHEMA} result (schema_name is {attrs.get('schema_name')!r})")
    if attrs.get("schema_version") != DETAIL_VERSION:
        raise InputError(path, f"schema version {attrs.get('schema_version')!r}, this code reads {DETAIL_VERSION}")
    if "occupancy" not in root:
        raise InputError(path, "no occupancy array")
    arr = root["occupancy"]
    if not isinstance(arr, zarr.Array):
        raise InputError(path, "occupancy is a group, not an array")
    if arr.ndim != 3 or len(set(arr.shape)) != 1 or arr.dtype != bool or arr.shape[0] > MAX_RESOLUTION:
        raise InputError(path, f"occupancy must be a cubic bool grid of at most {MAX_RESOLUTION}, got {arr.shape} {arr.dtype}")
    try:
        origin, pitch = np.asarray(attrs["origin_m"], float), float(attrs["pitch_m"])  # type: ignore[arg-type]
    except (KeyError, TypeError, ValueError):
        raise InputError(path, "no valid origin_m and pitch_m attributes") from None
    return VoxelGrid(np.asarray(arr[:], bool), origin, pitch)


SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "detail.v1.json"   # storage_schemas/ links here


def validate_detail(path: str | Path) -> list[str]:
    """Every problem of a detail result, one line each (empty if it is good): its attributes
    against ``detail.v1.json``, then the ``occupancy`` array (a bool cube of a design-space
    grid, chunked, z/y/x), ``pitch_m`` = 48 / R, and ``mass_voxels`` against the data, read
    slab by slab (a 512^3 result is never held whole)."""
    import jsonschema
    import zarr

    from archcomplete.design_space import DESIGN_SPACE_M, RESOLUTIONS, pitch_m

    root = zarr.open_group(str(path), mode="r")
    attrs = dict(root.attrs)
    schema = json.loads(SCHEMA_PATH.read_text())
    problems = [f"attributes{''.join(f'/{p}' for p in e.absolute_path)}: {e.message}"
                for e in sorted(jsonschema.Draft202012Validator(schema).iter_errors(attrs), key=str)]
    if "occupancy" not in root:
        return problems + ["occupancy: no such array"]
    arr = root["occupancy"]
    if not isinstance(arr, zarr.Array):
        return problems + ["occupancy: a group, not an array"]
    R = arr.shape[0]
    if arr.dtype != bool or arr.ndim != 3 or len(set(arr.shape)) != 1 or R not in RESOLUTIONS:
        return problems + [f"occupancy: {arr.dtype} {list(arr.shape)}, expected a bool cube of "
                           f"{', '.join(map(str, RESOLUTIONS))}"]
    names = [str(n) for n in (getattr(arr.metadata, "dimension_names", None) or ())]
    if names != ["z", "y", "x"]:
        problems.append(f"occupancy: dimension names {names}, expected ['z', 'y', 'x']")
    if max(arr.chunks) > ZARR_CHUNK:
        problems.append(f"occupancy: chunks {list(arr.chunks)}, at most {ZARR_CHUNK} per axis "
                        "(readers go slab by slab)")
    pitch = attrs.get("pitch_m")
    if isinstance(pitch, (int, float)) and abs(pitch - pitch_m(R)) > 1e-9:
        problems.append(f"attributes: pitch_m {pitch}, but a {R}^3 grid over {DESIGN_SPACE_M:g} m has "
                        f"{pitch_m(R):g} m voxels")
    mass = 0
    for z in range(0, R, ZARR_CHUNK):
        mass += int(np.count_nonzero(np.asarray(arr[z:z + ZARR_CHUNK])))
    if isinstance(attrs.get("mass_voxels"), int) and attrs["mass_voxels"] != mass:
        problems.append(f"attributes: mass_voxels {attrs['mass_voxels']}, but occupancy holds {mass}")
    return problems

