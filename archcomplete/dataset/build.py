"""The dataset build: house files (or procedural houses) -> the Zarr dataset store.

The unit of work is a shard: ``houses_per_shard`` consecutive house samples and their
chunks, computed and written by exactly one task (``build_shard``), then marked complete.
A killed build restarted with the same inputs skips the marked shards and rewrites any
half-written one, so it ends bit for bit where an uninterrupted build would. Shards run on
a Dask cluster: a local one by default, or an existing scheduler by address.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from archcomplete import __version__
from archcomplete.dataset.augment import Augmentation, apply_to_grid, apply_to_points, draw_augmentations
from archcomplete.dataset.pyramid import chunk_origins, crop_pyramid, sample_surface_points
from archcomplete.design_space import DESIGN_RESOLUTION, DESIGN_SPACE_M, FINE_PITCH_M, pitch_m
from archcomplete.errors import InputError, OptionError, first_line
from archcomplete.files import replacing_folder, require_folder_place, sha256_of
from archcomplete.geometry.ingest import IngestConfig, house_sources
from archcomplete.geometry.part import DEFAULT_DROP
from archcomplete.geometry.raster import or_pool
from archcomplete.seeds import check_seed
from archcomplete.store.hold import StoreHold
from archcomplete.store.layout import (
    CHUNKS_PER_HOUSE,
    LEVEL_SIZES,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    level_pitch_m,
    shard_count,
)

PROCEDURAL_PREFIX = "procedural:"


@dataclass(frozen=True)
class BuildConfig:
    """What decides the store's content (its hash is the store's ``config_hash``)."""

    augment: int = 1
    free_angle: bool = False
    houses_per_shard: int = 16
    seed: int = 0
    drop: tuple[str, ...] = tuple(sorted(DEFAULT_DROP))
    ingest: IngestConfig = field(default_factory=IngestConfig)

    def __post_init__(self) -> None:
        if self.augment < 1:
            raise OptionError("augment must be at least 1")
        if self.houses_per_shard < 1:
            raise OptionError("houses_per_shard must be at least 1")
        check_seed(self.seed)

    def hash(self) -> str:
        blob = json.dumps(asdict(self), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


@dataclass(frozen=True)
class HouseJob:
    """One house sample: a source and one augmentation of it."""

    index: int
    source: str           # a file path, or procedural:SEED:INDEX
    source_index: int
    sha256: str
    aug: Augmentation


MAX_HOUSES = 200_000   # about 13 GB of store: 130 times the paper's 1500 houses


def plan_build(sources: Sequence[str | Path], procedural: int, cfg: BuildConfig) -> list[HouseJob]:
    """Every house sample of the build, in store order; a build of more than ``MAX_HOUSES``
    is refused before any file is read (a slip of ``--procedural`` or ``--augment`` planned
    without end, then ran out of memory)."""
    files = house_sources(sources)
    planned = (len(files) + procedural) * cfg.augment
    if planned > MAX_HOUSES:
        raise OptionError(f"a build of {planned:,} houses ({len(files) + procedural:,} sources x {cfg.augment} "
                          f"variants) is more than one store holds ({MAX_HOUSES:,}; the paper's dataset is 1,500): "
                          "lower --procedural or --augment, or split the sources over several stores")
    entries: list[tuple[str, str]] = []
    for path in files:
        try:
            digest = sha256_of(path)
        except OSError:
            digest = ""  # unreadable: ingest records the reason
        entries.append((str(path), digest))
    for i in range(procedural):
        name = f"{PROCEDURAL_PREFIX}{cfg.seed}:{i}"
        entries.append((name, hashlib.sha256(f"{name}:{__version__}".encode()).hexdigest()))
    jobs = []
    for s_i, (source, digest) in enumerate(entries):
        for aug in draw_augmentations(cfg.augment, cfg.seed, s_i, cfg.free_angle):
            jobs.append(HouseJob(len(jobs), source, s_i, digest, aug))
    return jobs


def build_code_digest() -> str:
    """The digest of the code a build runs (``code_digest``): part of the plan, so a store
    built by other code is another store, and of every shard's cache key."""
    from archcomplete.code_digest import step_code_digest

    return step_code_digest("data")


def plan_hash(jobs: Sequence[HouseJob], cfg: BuildConfig, code: str | None = None) -> str:
    code = code or build_code_digest()
    blob = json.dumps([[j.source, j.sha256, asdict(j.aug)] for j in jobs] + [cfg.hash(), __version__, code]).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _load_parts(source: str, cfg: BuildConfig) -> tuple[list, list[str]]:
    """(parts, the house's warnings: what the grid lacks that the file holds)."""
    if source.startswith(PROCEDURAL_PREFIX):
        from archcomplete.geometry.procedural import generate_house

        seed, index = map(int, source[len(PROCEDURAL_PREFIX):].split(":"))
        return generate_house(seed, index)[0], []
    from archcomplete.geometry.ingest import load_house

    house = load_house(source, cfg.ingest)
    return house.parts, house.warnings


def _house_samples(jobs: Sequence[HouseJob], cfg: BuildConfig) -> tuple[dict, dict]:
    """Arrays for the jobs of one source (its augmentations), and stats."""
    from archcomplete.geometry.part import Part
    from archcomplete.geometry.voxelize import select_parts, voxelize_parts

    parts, warnings = _load_parts(jobs[0].source, cfg)
    kept, dropped = select_parts(parts, cfg.drop)
    grid = voxelize_parts(parts, 512, drop=cfg.drop)
    _refuse_cropped(grid.report, jobs[0].source, cfg, "")
    surface = trimesh.util.concatenate([p.mesh for p in kept])
    points = sample_surface_points(surface, CHUNKS_PER_HOUSE, seed=cfg.seed * 1_000_003 + jobs[0].source_index)
    points_design = points - grid.origin_m
    out = []
    for job in jobs:
        if job.aug.angle_deg:  # a free angle: rotate the geometry and voxelise again
            m = job.aug.matrix(FINE_PITCH_M)
            turned = []
            for p in kept:
                mesh = p.mesh.copy()
                mesh.apply_translation(-grid.origin_m)
                mesh.apply_transform(m)
                if job.aug.mirror:
                    mesh.invert()
                turned.append(Part(mesh, p.label, p.name))
            turned_grid = voxelize_parts(turned, 512, drop=(), origin_m=(0.0, 0.0, 0.0))
            _refuse_cropped(turned_grid.report, job.source, cfg, f"turned by {job.aug.angle_deg:g} degrees, it ")
            occ = turned_grid.occ
        else:
            occ = apply_to_grid(grid.occ, job.aug)
        pts = apply_to_points(points_design, job.aug, FINE_PITCH_M) / FINE_PITCH_M
        origins = chunk_origins(pts)
        pyramid = crop_pyramid(occ, origins)
        out.append({
            "houses": or_pool(occ, 8),
            "house_origin_m": grid.origin_m,
            "house_transform": job.aug.matrix(FINE_PITCH_M),
            "chunk_origin_zyx": origins.astype(np.int32),
            "chunk_origin_m": (origins[:, ::-1] * FINE_PITCH_M).astype(np.float64),
            **{f"l{s}": pyramid.levels[s] for s in LEVEL_SIZES},
        })
    return out, {"parts_dropped": len(dropped) * len(jobs), "surface_only": sum(not p.closed for p in kept),
                 "warnings": warnings}


def _refuse_cropped(report, source: str, cfg: BuildConfig, how: str) -> None:
    """A house that does not fit the design cube would be stored cut off at its faces, a
    damaged training example that no one was told of; --force keeps it, cropped."""
    if report.cropped and not cfg.ingest.force:
        raise InputError(source, f"{how}{report.cropped_reason()} (--force keeps it, cropped)")


def build_shard(store: str, shard: int, jobs: Sequence[HouseJob], cfg: BuildConfig) -> dict:
    """Compute and write one shard's houses and chunks, then mark it complete.
    Bad sources are recorded (house_valid false, the reason in the stats) and skipped."""
    from archcomplete.store.zarr_store import mark_done, read_marker, write_rows

    done = read_marker(store, shard)
    if done is not None:
        return done
    t0 = time.perf_counter()
    n = len(jobs)
    arrays = _empty_arrays(n)
    stats: dict[str, Any] = {"shard": shard, "houses_in": n, "valid": 0, "parts_dropped": 0, "failures": [],
                             "warnings": [], "chunks_written": 0}
    by_source: dict[int, list[HouseJob]] = {}
    for j in jobs:
        by_source.setdefault(j.source_index, []).append(j)
    first = jobs[0].index
    for group in by_source.values():
        try:
            samples, s = _house_samples(group, cfg)
        except InputError as exc:
            stats["failures"].append({"source": group[0].source, "reason": exc.reason})
            samples = None
        except ValueError as exc:  # e.g. every part dropped, a jitter out of the cube
            stats["failures"].append({"source": group[0].source, "reason": str(exc)})
            samples = None
        for k, job in enumerate(group):
            r = job.index - first
            arrays["house_source"][r] = job.source
            arrays["house_sha256"][r] = job.sha256
            arrays["house_aug_id"][r] = job.aug.aug_id
            arrays["chunk_house"][r * CHUNKS_PER_HOUSE:(r + 1) * CHUNKS_PER_HOUSE] = job.index
            if samples is None:
                arrays["house_transform"][r] = job.aug.matrix(FINE_PITCH_M)
                continue
            arrays["house_valid"][r] = True
            rows = slice(r * CHUNKS_PER_HOUSE, (r + 1) * CHUNKS_PER_HOUSE)
            for name, value in samples[k].items():
                if name.startswith("l") or name.startswith("chunk_"):
                    arrays[name][rows] = value
                else:
                    arrays[name][r] = value
            stats["valid"] += 1
            stats["chunks_written"] += CHUNKS_PER_HOUSE
        if samples is not None:
            stats["parts_dropped"] += s["parts_dropped"]
            stats["warnings"] += [{"source": group[0].source, "warning": w} for w in s["warnings"]]
    write_rows(store, slice(first, first + n), arrays)
    stats["seconds"] = round(time.perf_counter() - t0, 3)
    mark_done(store, shard, stats)
    return stats


def _empty_arrays(n: int) -> dict[str, np.ndarray]:
    m = n * CHUNKS_PER_HOUSE
    arrays = {
        "houses": np.zeros((n, 64, 64, 64), bool),
        "house_valid": np.zeros(n, bool),
        "house_source": np.full(n, "", dtype=object),
        "house_sha256": np.full(n, "", dtype=object),
        "house_aug_id": np.zeros(n, np.int32),
        "house_transform": np.zeros((n, 4, 4)),
        "house_origin_m": np.zeros((n, 3)),
        "chunk_house": np.zeros(m, np.int64),
        "chunk_origin_zyx": np.zeros((m, 3), np.int32),
        "chunk_origin_m": np.zeros((m, 3)),
    }
    for s in LEVEL_SIZES:
        arrays[f"l{s}"] = np.zeros((m, s, s, s), bool)
    return arrays


def shards_of(jobs: Sequence[HouseJob], houses_per_shard: int) -> list[list[HouseJob]]:
    return [list(jobs[i:i + houses_per_shard]) for i in range(0, len(jobs), houses_per_shard)]


def root_attributes(jobs: Sequence[HouseJob], cfg: BuildConfig) -> dict:
    code = build_code_digest()
    return {
        "schema_name": SCHEMA_NAME,
        "schema_version": SCHEMA_VERSION,
        "units": "m",
        "axis_order": "zyx",
        "design_space_m": DESIGN_SPACE_M,
        "voxel_size_m": {"houses": pitch_m(DESIGN_RESOLUTION), **{f"l{s}": level_pitch_m(s) for s in LEVEL_SIZES}},
        "fine_pitch_m": FINE_PITCH_M,
        "chunk_size_m": 6.0,
        "chunks_per_house": CHUNKS_PER_HOUSE,
        "houses_per_shard": cfg.houses_per_shard,
        "n_houses": len(jobs),
        "n_chunks": len(jobs) * CHUNKS_PER_HOUSE,
        "code_version": __version__,
        "code_digest": code,
        "config_hash": cfg.hash(),
        "plan_hash": plan_hash(jobs, cfg, code),
        "config": json.loads(json.dumps(asdict(cfg), default=str)),
        "complete": False,
    }


OVERWRITE_MODES = {False: "never", True: "always", "never": "never", "always": "always", "changed": "changed"}


def overwrite_mode(overwrite: bool | str) -> str:
    """``False``/"never": resume the same plan, refuse another; ``True``/"always": replace
    whatever is there; "changed": resume the same plan, replace a store of another plan."""
    try:
        return OVERWRITE_MODES[overwrite]
    except (KeyError, TypeError):
        raise OptionError(f"overwrite must be True, False or 'changed', got {overwrite!r}") from None


def prepare_store(out: str | Path, jobs: Sequence[HouseJob], cfg: BuildConfig,
                  overwrite: bool | str = False) -> str:
    """Create the store for this plan, or reopen it to resume the same plan.

    A store of another plan is refused, unless ``overwrite`` is True (replace whatever store
    is there) or "changed" (replace it; the same plan is resumed, not rebuilt); a place that
    holds files but no store is never replaced. A local store
    is created in a temporary folder renamed into place, so a store that exists was
    created whole. Object stores have no rename: a URL is created in place and its plan
    (``_build/plan.json``) written last, so a group without a plan is an interrupted
    creation, and is created again."""
    from archcomplete.store.location import Location
    from archcomplete.store.zarr_store import PLAN_FILE, create_store, write_plan

    mode = overwrite_mode(overwrite)
    loc = Location(out)
    attrs = root_attributes(jobs, cfg)
    plan = [{"index": j.index, "source": j.source, "sha256": j.sha256, "aug": asdict(j.aug)} for j in jobs]
    loc.require_bucket()
    local = loc.path          # None for a URL
    if local is not None:
        require_folder_place(local)
    # something is there (an empty local folder counts as nothing); asked once: on an object
    # store each asking is several requests
    occupied = loc.exists() and not (local is not None and local.is_dir() and not any(local.iterdir()))
    if occupied and not loc.has("zarr.json"):
        # not a store at all: --overwrite replaces a store, never a folder of other files (the
        # sources themselves, when --out names their folder)
        raise InputError(loc.path or loc.text, "holds files that are not a Zarr store; a build replaces only a "
                                               "store (with --overwrite): choose another --out, or empty it yourself")
    if occupied:
        if loc.is_url and _interrupted_creation(loc):
            loc.remove(first=PLAN_FILE)
        elif mode == "always":
            loc.remove(first=PLAN_FILE)
        elif _held_plan(loc, mode) == attrs["plan_hash"]:
            return loc.text
        elif mode == "never":
            raise InputError(loc.path or loc.text, "holds a store of other inputs, settings or code; pass --overwrite "
                                                   "(or --replace-changed) to replace it")
        else:
            loc.remove(first=PLAN_FILE)
    if loc.is_url:
        create_store(loc.text, len(jobs), cfg.houses_per_shard, attrs)
        write_plan(loc.text, plan)
        return loc.text
    out = loc.path
    with replacing_folder(out, out.name + ".creating") as tmp:
        create_store(tmp, len(jobs), cfg.houses_per_shard, attrs)
        write_plan(tmp, plan)
    return str(out)


def hold_prepared(hold: StoreHold, store: str, jobs: Sequence[HouseJob], cfg: BuildConfig) -> None:
    """Hold the store ``prepare_store`` created or replaced (``hold``, exclusive, held the one
    there before it, from before ``prepare_store`` until the build ends), and refuse it if
    another build replaced it in between."""
    from archcomplete.store.location import Location

    hold.hold()
    if hold.fd is not None and _held_plan(Location(store), "never") != plan_hash(jobs, cfg):
        raise InputError(store, "was replaced by another data build as this one began; run the command again "
                                "when that one has ended")


def _interrupted_creation(loc) -> bool:
    """A URL holding our group (or a bare one: its attributes come after its arrays) but no
    plan: a creation or a removal that was cut short."""
    from archcomplete.store.zarr_store import PLAN_FILE, root_attributes_raw

    if loc.has(PLAN_FILE):
        return False
    attrs = root_attributes_raw(loc.text)
    return attrs is not None and (not attrs or attrs.get("schema_name") == SCHEMA_NAME)


def _held_plan(loc, mode: str) -> str | None:
    """The plan hash of the dataset store at ``loc``; what is not one is refused, except that
    "changed" counts a dataset store of another schema version as another plan (None)."""
    from archcomplete.store.zarr_store import open_root, root_attributes_raw

    try:
        return open_root(loc.path or loc.text).attrs.get("plan_hash")
    except InputError:
        attrs = root_attributes_raw(loc.path or loc.text)
        if mode == "changed" and attrs and attrs.get("schema_name") == SCHEMA_NAME:
            return None
        raise


def built_already(out: str | Path, jobs: Sequence[HouseJob], cfg: BuildConfig,
                  overwrite: bool | str = False) -> dict | None:
    """The summary of the store at ``out`` when it is this plan's and built whole, so that the
    build has nothing to write; None when it has (or ``overwrite`` is True). Read under a shared
    hold, so a build of nothing runs beside the trainings that read the store: asking for the
    exclusive hold first refused it as "in use by a training" (a scheduled data flow failed
    while its last retrain ran). None too while another build writes it: the build's own
    exclusive hold then refuses it, naming that build."""
    from archcomplete.store.zarr_store import done_shards, open_root

    if overwrite_mode(overwrite) == "always":
        return None
    reading = StoreHold(out, exclusive=False)
    try:
        reading.hold()
    except InputError:
        return None      # being written
    try:
        attrs = dict(open_root(out).attrs)
        n_shards = shard_count(len(jobs), cfg.houses_per_shard)
        summary = attrs.get("summary")
        if (attrs.get("plan_hash") != plan_hash(jobs, cfg) or not attrs.get("complete")
                or not isinstance(summary, dict) or not done_shards(out) >= set(range(n_shards))):
            return None
        return summary | {"bytes_on_disk": _bytes_on_disk(out), "complete": True}
    except InputError:
        return None      # no store there, or not one: the build itself says what is wrong with it
    finally:
        reading.release()


def finalize_store(out: str | Path, shard_stats: Sequence[dict]) -> dict:
    """Record the summary and mark the store complete (only when every shard is)."""
    from archcomplete.store.zarr_store import done_shards, open_root, shard_plan

    root = open_root(out, mode="r+")
    n_shards = shard_count(*shard_plan(root))
    stats = sorted(shard_stats, key=lambda s: s["shard"])
    failures = [f for s in stats for f in s["failures"]]
    summary = {
        "houses_in": sum(s["houses_in"] for s in stats),
        "houses_valid": sum(s["valid"] for s in stats),
        "parts_dropped": sum(s["parts_dropped"] for s in stats),
        "chunks_written": sum(s["chunks_written"] for s in stats),
        "failures_by_reason": dict(Counter(f["reason"] for f in failures)),
        "failures": failures,
        # a stored house that lacks what its file holds (geometry that could not be made); shards
        # built before warnings were kept have none
        "warnings": [w for s in stats for w in s.get("warnings", [])],
        "bytes_on_disk": _bytes_on_disk(out),
    }
    complete = done_shards(out) >= set(range(n_shards))
    root.attrs.update({"summary": {k: v for k, v in summary.items() if k != "bytes_on_disk"},
                       "complete": complete})
    return summary | {"complete": complete}


def _bytes_on_disk(path: str | Path) -> int:
    from archcomplete.store.location import Location

    return Location(path).nbytes()


def run_build(sources: Sequence[str | Path], out: str | Path, procedural: int = 0,
              cfg: BuildConfig | None = None, workers: int = 2, dask_address: str | None = None,
              overwrite: bool | str = False, progress: Callable[[int, int], None] | None = None) -> dict:
    """Plan, create (or resume) the store, build every shard on Dask, finalise.
    ``overwrite``: False, True or "changed" (see ``prepare_store``)."""
    from archcomplete.store.location import is_url, protocol

    cfg = cfg or BuildConfig()
    overwrite_mode(overwrite)
    if is_url(out) and protocol(str(out)) == "memory":
        raise InputError(out, "a memory:// store lives in one process; the build's Dask workers cannot write it "
                              "(build to a path or an object-store URL, then copy)")
    from archcomplete.faults import fault_context

    jobs = plan_build(sources, procedural, cfg)
    if not jobs:
        raise OptionError("nothing to build: give SOURCE files or folders, or --procedural N")
    where = f"store {out}"
    with fault_context(where, "creating the store", RESUME_ADVICE):   # an object store out of reach: one line
        summary = built_already(out, jobs, cfg, overwrite)            # beside the trainings reading it
    if summary is not None:
        n_shards = shard_count(len(jobs), cfg.houses_per_shard)
        if progress is not None:
            progress(n_shards, n_shards)
        return summary
    client = connect_scheduler(dask_address) if dask_address else None   # before the store exists
    try:
        with StoreHold(out, exclusive=True) as hold:   # one writer, and no reader, while it is built
            with fault_context(where, "creating the store", RESUME_ADVICE):
                store = prepare_store(out, jobs, cfg, overwrite)
                hold_prepared(hold, store, jobs, cfg)
            shards = shards_of(jobs, cfg.houses_per_shard)
            stats = run_shards(store, shards, cfg, workers, client, progress)
            with fault_context(where, "finalising the store", RESUME_ADVICE):
                return finalize_store(store, stats)
    finally:
        if client is not None:
            client.close()


RESUME_ADVICE = ("fix that (free space, permissions, the connection) and run the same command again: the build "
                 "resumes at the first shard not written")


def local_cluster(workers: int):
    """A Dask cluster of ``workers`` one-thread processes on this machine, reachable on
    loopback only, without a dashboard. Its scheduler still serves HTTP (health, metrics): on
    a free port, since the default 8787 collided, with a warning, when two builds ran at once."""
    import logging

    from dask.distributed import LocalCluster

    # the workers' own error logs would repeat a failed shard's traceback on the console;
    # the failure reaches the caller as the shard's exception (and, if actionable, one line)
    return LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                        silence_logs=logging.CRITICAL)


SCHEDULER_TIMEOUT_S = 30   # Dask's own default for a connection


def check_scheduler(address: str, timeout_s: float | None = None) -> None:
    """Refuse, in one line (``OptionError``), an ``address`` where no Dask scheduler answers,
    before the store is touched. Asked with one bare connection, not a ``Client``: a ``Client`` that fails in its
    constructor leaves its event-loop thread running, and the garbage collector later closed
    it from whichever thread allocated next, which stalled the next cluster's start for 10 s."""
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from distributed.comm import connect
    from distributed.security import Security

    timeout_s = SCHEDULER_TIMEOUT_S if timeout_s is None else timeout_s
    credentials = Security().get_connection_args("client")     # a tls:// scheduler's, from Dask's config, as a Client's

    async def answer() -> None:
        comm = await connect(address, timeout=timeout_s, **credentials)
        await comm.close()

    try:    # its own thread, since a flow may call this inside a running event loop
        with ThreadPoolExecutor(1, thread_name_prefix="scheduler-check") as pool:
            pool.submit(asyncio.run, answer()).result()
    except ValueError as exc:       # Dask's parse of the address: no port, an unknown scheme
        raise OptionError(f"Dask scheduler {address}: {first_line(exc)} (an address reads tcp://HOST:PORT)") \
            from exc
    except TypeError as exc:        # a tls:// address, and no TLS settings in Dask's config
        if not address.startswith("tls://"):
            raise
        raise OptionError(f"Dask scheduler {address}: a tls:// scheduler needs this client's certificates in Dask's "
                          "config (distributed.comm.tls.ca-file, .client.cert and .client.key), and none are set") \
            from exc
    except (OSError, TimeoutError) as exc:
        raise OptionError(f"Dask scheduler {address}: nothing answered there within {timeout_s:g} s; start the "
                          "scheduler or correct the address (the store was not touched)") from exc


def connect_scheduler(address: str, timeout_s: float | None = None):
    """A Dask client of the scheduler at ``address``, or one line (``OptionError``) saying why
    not. Asked before anything is written: a mistyped address ended in Dask's traceback, and
    one that did not answer in "the connection ... was lost", each after the store was made."""
    from dask.distributed import Client

    timeout_s = SCHEDULER_TIMEOUT_S if timeout_s is None else timeout_s
    check_scheduler(address, timeout_s)
    try:
        return Client(address, timeout=timeout_s)
    except (OSError, TimeoutError) as exc:       # it answered the check, then went away
        raise OptionError(f"Dask scheduler {address}: it stopped answering while the build connected ("
                          f"{first_line(exc)}); start it again and rerun (the store was not touched)") from exc


def run_shards(store: str, shards: Sequence[Sequence[HouseJob]], cfg: BuildConfig, workers: int,
               client=None, progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """One Dask task per shard (so one writer per shard), results gathered as they finish; on
    ``client``'s cluster, or on a local cluster of ``workers`` processes started for them."""
    from dask.distributed import Client, as_completed

    from archcomplete.faults import fault_context

    step = progress or (lambda done, total: None)
    cluster = own_client = None
    if client is None:
        cluster = local_cluster(workers)
        client = own_client = Client(cluster)
    try:
        futures = {client.submit(build_shard, store, s_i, list(jobs), cfg, key=f"shard-{s_i}-{store}", pure=False): s_i
                   for s_i, jobs in enumerate(shards)}
        results = []
        step(0, len(futures))
        for k, fut in enumerate(as_completed(futures), 1):
            with fault_context(f"store {store}", f"shard {futures[fut]}", RESUME_ADVICE):
                results.append(fut.result())
            step(k, len(futures))
        return results
    finally:
        if own_client is not None:
            own_client.close()
        if cluster is not None:
            cluster.close()
