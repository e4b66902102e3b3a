"""The layout of a dataset store (schema ``archcomplete.dataset`` v1): array names, shapes,
dtypes, dimension names, chunking and sharding. One place that writers, the validator and
the JSON schema in ``storage_schemas/dataset.v1.json`` agree on."""

from __future__ import annotations

from dataclasses import dataclass

SCHEMA_NAME = "archcomplete.dataset"
SCHEMA_VERSION = 1
CHUNKS_PER_HOUSE = 100
LEVEL_SIZES = (8, 16, 32, 64)
# samples of each level per inner (compressed) chunk, 50 KB-2.6 MB raw: zarr's cost per
# inner chunk, not the bytes, dominates reads (10 l64 patches per chunk read 2.6x faster
# than 1), and a loader reads whole blocks anyway
INNER_SAMPLES = {8: 100, 16: 100, 32: 50, 64: 10}
BUILD_DIR = "_build"   # plan and per-shard completion markers, inside the store


def level_pitch_m(size: int) -> float:
    """Voxel edge of a chunk level: a 6 m chunk at ``size`` voxels."""
    return 6.0 / size


@dataclass(frozen=True)
class ArraySpec:
    name: str
    dtype: str
    dims: tuple[str, ...]
    tail: tuple[int, ...]     # shape after the leading (house or chunk) axis
    per: str                  # "house" or "chunk"
    inner: int                # leading-axis samples per inner chunk (per house for chunk arrays)
    sharded: bool
    description: str


def array_specs() -> list[ArraySpec]:
    specs = [
        ArraySpec("houses", "bool", ("house", "z", "y", "x"), (64, 64, 64), "house", 1, True,
                  "house occupancy at 64^3 over the 48 m cube (0.75 m voxels), [z, y, x], true = mass"),
        ArraySpec("house_valid", "bool", ("house",), (), "house", 0, False,
                  "false where the source failed (its grid and chunks are empty); see failures"),
        ArraySpec("house_source", "str", ("house",), (), "house", 0, False,
                  "the source file (or procedural:SEED:INDEX)"),
        ArraySpec("house_sha256", "str", ("house",), (), "house", 0, False, "sha256 of the source file's bytes"),
        ArraySpec("house_aug_id", "int32", ("house",), (), "house", 0, False, "augmentation id, 0 = as modelled"),
        ArraySpec("house_transform", "float64", ("house", "row", "col"), (4, 4), "house", 0, False,
                  "augmentation as a 4x4 transform of design-space metres"),
        ArraySpec("house_origin_m", "float64", ("house", "xyz"), (3,), "house", 0, False,
                  "x, y, z (m) of the design cube's min corner in the source's frame, before augmentation"),
        ArraySpec("chunk_house", "int64", ("chunk",), (), "chunk", 0, False, "index of the chunk's house"),
        ArraySpec("chunk_origin_zyx", "int32", ("chunk", "zyx"), (3,), "chunk", 0, False,
                  "chunk min corner in fine (512^3) voxels, [z, y, x]; multiples of 8"),
        ArraySpec("chunk_origin_m", "float64", ("chunk", "xyz"), (3,), "chunk", 0, False,
                  "chunk min corner x, y, z in metres from the design cube's min corner"),
    ]
    for s in LEVEL_SIZES:
        specs.append(ArraySpec(f"l{s}", "bool", ("chunk", f"z_l{s}", f"y_l{s}", f"x_l{s}"), (s, s, s),
                               "chunk", INNER_SAMPLES[s], True,
                               f"6 m chunk at {s}^3 ({level_pitch_m(s):g} m voxels), [z, y, x]; "
                               + ("the 64^3 crop of the house's 512^3 grid" if s == 64 else
                                  f"the OR-pool of l64 by {64 // s}")))
    return specs


def leading(spec: ArraySpec, n_houses: int) -> int:
    return n_houses if spec.per == "house" else n_houses * CHUNKS_PER_HOUSE


def shard_count(houses: int, houses_per_shard: int) -> int:
    """Shards (writers, completion markers) a store of ``houses`` has: the last may be short."""
    return -(-houses // houses_per_shard)


def shard_rows(spec: ArraySpec, houses_per_shard: int) -> int:
    """Rows of the leading axis one shard (one writer) covers."""
    return houses_per_shard * (1 if spec.per == "house" else CHUNKS_PER_HOUSE)
