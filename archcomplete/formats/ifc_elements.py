"""A voxel design's mass split into building elements a BIM tool can work with: horizontal
plates (slabs), vertical plates (walls along x or along y) and the rest (proxies), each a
connected piece, each a set of disjoint boxes that tile its voxels exactly; and the storeys
the slabs define.

Why this way. Run lengths on the raw mass cannot tell a slab from the wall standing on it
(the voxel under a wall is tall, the voxel in a slab under a wall is wide), so the slabs are
found first on the mass *opened* by a square ``span`` x ``span`` x 1 (only what is
horizontally extended survives: slab layers, continuous under walls; walls, stairs and
sloped roofs are removed), as the voxels whose vertical run in it is at most ``plate``
thick. On the rest, a voxel is a wall along x when its y run is thin (at most ``plate``)
and shorter than its x run, along y likewise; the small blocks where walls meet (corners,
T-junctions: wide both ways) join the wall they touch most. Everything else is a proxy.
Thresholds are metres (a plate at least two voxels, as coarse grids draw thin parts one or
two voxels thick), so one rule serves 64^3 (0.75 m) to 512^3.

Elements are the face-connected pieces of each kind, cleaned so that a detailed design's
noise does not become thousands of elements: pieces under ``min_piece_m3`` join the
neighbour they share most faces (else edges or corners) with, specks touching nothing are
proxies, a "wall" lower than ``span`` (a roof's stepped layer, a run of specks) is a proxy,
and proxies at most two voxels apart are one element (a stair's treads, a speck cloud).

The boxes come from a greedy merge (x runs, then rows, then layers), so a clean wall is
one box and a wall with windows a handful, never one element per voxel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import ndimage

from archcomplete.voxels.merged_mesh import rows_as_array

SLAB, WALL_X, WALL_Y, PROXY = 1, 2, 3, 4
KINDS = {SLAB: "slab", WALL_X: "wall", WALL_Y: "wall", PROXY: "proxy"}


@dataclass(frozen=True)
class SplitConfig:
    plate_m: float = 0.8          # a plate is at most this thick
    span_m: float = 1.5           # a slab spans at least this much both ways
    storey_gap_m: float = 1.0     # slab levels closer than this are one storey
    min_storey_area_m2: float = 4.0
    min_storey_share: float = 0.25   # ... and a level's slabs cover this share of the largest level's
    min_piece_m3: float = 0.25    # smaller pieces join a neighbour (at least 2 voxels)


@dataclass
class Element:
    """One piece of mass: ``kind`` slab, wall or proxy; ``boxes`` (n, 6) int of
    [z0, y0, x0, z1, y1, x1) voxel boxes (half-open, grid indices) that tile it exactly."""

    kind: str
    boxes: np.ndarray
    voxels: int
    axis: str = ""                # walls: "x" or "y", the direction they run in

    @property
    def lo(self) -> np.ndarray:
        return self.boxes[:, :3].min(axis=0)

    @property
    def hi(self) -> np.ndarray:
        return self.boxes[:, 3:].max(axis=0)

    @property
    def is_box(self) -> bool:
        return len(self.boxes) == 1

    @property
    def base(self) -> int:
        """The z where most of the element starts: the volume-weighted median of its boxes'
        bottoms (a slab's main layer, not the stair landing fused to its underside)."""
        b = self.boxes[np.argsort(self.boxes[:, 0], kind="stable")]
        vol = np.prod(b[:, 3:] - b[:, :3], axis=1)
        return int(b[np.searchsorted(np.cumsum(vol), vol.sum() / 2), 0])


@dataclass
class Storey:
    index: int
    level: int                    # grid z index of the storey's base
    elevation_m: float            # above the design cube's floor


def _voxels(length_m: float, pitch_m: float) -> int:
    return max(1, int(np.floor(length_m / pitch_m + 1e-9)))


def _span(pitch_m: float, cfg: SplitConfig) -> int:
    """``span_m`` in voxels, odd (a centred window opens exactly)."""
    return _voxels(cfg.span_m, pitch_m) | 1


def classify(occ: np.ndarray, pitch_m: float, cfg: SplitConfig = SplitConfig()) -> np.ndarray:
    """uint8 [z, y, x]: 0 void, SLAB, WALL_X, WALL_Y or PROXY per voxel."""
    occ = np.asarray(occ, bool)
    plate = max(2, _voxels(cfg.plate_m, pitch_m))              # coarse grids draw thin parts 1-2 voxels thick
    span = _span(pitch_m, cfg)
    m = occ.view(np.uint8)
    opened = ndimage.minimum_filter1d(m, span, axis=2, mode="constant", cval=0)
    opened = ndimage.minimum_filter1d(opened, span, axis=1, mode="constant", cval=0)
    opened = ndimage.maximum_filter1d(opened, span, axis=2, mode="constant", cval=0)
    opened = ndimage.maximum_filter1d(opened, span, axis=1, mode="constant", cval=0).astype(bool) & occ
    labels = np.zeros(occ.shape, np.uint8)
    slab = opened & (run_lengths(opened, 0) <= plate)
    labels[slab] = SLAB
    rest = occ & ~slab
    ty, tx = run_lengths(rest, 1), run_lengths(rest, 2)
    wall_x = rest & (ty <= plate) & (ty < tx)
    wall_y = rest & (tx <= plate) & (tx < ty)
    labels[wall_x] = WALL_X
    labels[wall_y] = WALL_Y
    labels[rest & ~wall_x & ~wall_y] = PROXY
    _join_wall_junctions(labels, plate)
    return labels


def _join_wall_junctions(labels: np.ndarray, plate: int) -> None:
    """Proxy pieces no wider than a plate both ways that touch walls (where walls meet, and
    square posts between windows) become part of the wall kind they share most faces with."""
    comps, n = ndimage.label(labels == PROXY)
    if not n:
        return
    thin = np.array([False] + [s[1].stop - s[1].start <= plate and s[2].stop - s[2].start <= plate
                               for s in ndimage.find_objects(comps)])
    piece, other = _face_pairs(comps, labels)
    nx = np.bincount(piece[other == WALL_X], minlength=n + 1)
    ny = np.bincount(piece[other == WALL_Y], minlength=n + 1)
    becomes = np.zeros(n + 1, np.uint8)
    becomes[thin & (nx > 0) & (nx >= ny)] = WALL_X
    becomes[thin & (ny > nx)] = WALL_Y
    joined = becomes[comps]
    labels[joined > 0] = joined[joined > 0]


def _face_pairs(ids: np.ndarray, other: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(id, what lies across a face) for every face between a voxel of a piece (``ids`` > 0)
    and a different neighbour (in ``other``, default ``ids``; 0 there is skipped), both ways."""
    other = ids if other is None else other
    out_a, out_b = [], []
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        for here, there in ((tuple(lo), tuple(hi)), (tuple(hi), tuple(lo))):
            a, b = ids[here], other[there]
            m = (a > 0) & (b > 0) & ((a != b) if other is ids else True)
            out_a.append(a[m])
            out_b.append(b[m])
    return np.concatenate(out_a).astype(np.int64), np.concatenate(out_b).astype(np.int64)


_FACES = ndimage.generate_binary_structure(3, 1)
_ALL = ndimage.generate_binary_structure(3, 3)


def run_lengths(mask: np.ndarray, axis: int) -> np.ndarray:
    """int32: at each True voxel, the length of the run of True along ``axis`` through it."""
    m = np.ascontiguousarray(np.moveaxis(np.asarray(mask, bool), axis, -1))
    out = np.zeros(m.shape, np.int32)
    _runs_last_axis(m.reshape(-1, m.shape[-1]), out.reshape(-1, m.shape[-1]))
    return np.moveaxis(out, -1, axis)


@njit(cache=True)
def _runs_last_axis(m, out):
    n = m.shape[1]
    for r in range(m.shape[0]):
        i = 0
        while i < n:
            if not m[r, i]:
                i += 1
                continue
            j = i
            while j < n and m[r, j]:
                j += 1
            for k in range(i, j):
                out[r, k] = j - i
            i = j


@njit(cache=True)
def greedy_boxes(mask):
    """Disjoint boxes (n, 6) [z0, y0, x0, z1, y1, x1) tiling the True voxels: each grows
    from the first free voxel in raster order along x, then y, then z, as far as it stays
    inside the mask."""
    Z, Y, X = mask.shape
    used = np.zeros(mask.shape, np.bool_)
    out = []
    for z in range(Z):
        for y in range(Y):
            for x in range(X):
                if not mask[z, y, x] or used[z, y, x]:
                    continue
                x1 = x + 1
                while x1 < X and mask[z, y, x1] and not used[z, y, x1]:
                    x1 += 1
                y1 = y + 1
                while y1 < Y and _free(mask, used, z, z + 1, y1, y1 + 1, x, x1):
                    y1 += 1
                z1 = z + 1
                while z1 < Z and _free(mask, used, z1, z1 + 1, y, y1, x, x1):
                    z1 += 1
                used[z:z1, y:y1, x:x1] = True
                out.append((z, y, x, z1, y1, x1))
    return rows_as_array(out, 6)


@njit(cache=True, inline="always")
def _free(mask, used, z0, z1, y0, y1, x0, x1):
    for z in range(z0, z1):
        for y in range(y0, y1):
            for x in range(x0, x1):
                if not mask[z, y, x] or used[z, y, x]:
                    return False
    return True


def split_elements(occ: np.ndarray, pitch_m: float, cfg: SplitConfig = SplitConfig()) -> list[Element]:
    """The design's elements: connected pieces of each kind (pieces smaller than
    ``min_piece_m3`` joined to the neighbour they share most faces with, or, with none, taken
    as proxies; proxies at most two voxels apart one element), slabs first, then walls, then
    proxies, each ordered bottom to top."""
    occ = np.asarray(occ, bool)
    if not occ.any():
        return []
    nz = np.argwhere(occ)
    lo, hi = nz.min(axis=0), nz.max(axis=0) + 1
    crop = tuple(slice(a, b) for a, b in zip(lo, hi))
    labels = classify(occ[crop], pitch_m, cfg)
    ids, kinds = _piece_ids(labels)
    min_voxels = max(2, int(np.ceil(cfg.min_piece_m3 / pitch_m ** 3)))
    _absorb_small(ids, min_voxels)
    sizes = np.bincount(ids.ravel(), minlength=len(kinds))
    kinds[(sizes < min_voxels) & (np.arange(len(kinds)) > 0)] = PROXY   # specks with no neighbour: loose mass
    _demote_short_walls(ids, kinds, _span(pitch_m, cfg))
    kinds = _group_proxies(ids, kinds)
    slices = ndimage.find_objects(ids)
    elements = []
    for i, sl in enumerate(slices, start=1):
        if sl is None:
            continue
        piece = np.ascontiguousarray(ids[sl] == i)
        if not piece.any():
            continue
        boxes = greedy_boxes(piece)
        offset = np.array([s.start for s in sl] * 2) + np.concatenate([lo, lo])
        kind = int(kinds[i])
        elements.append(Element(KINDS[kind], boxes + offset, int(piece.sum()), {WALL_X: "x", WALL_Y: "y"}.get(kind, "")))
    order = {"slab": 0, "wall": 1, "proxy": 2}
    elements.sort(key=lambda e: (order[e.kind], int(e.lo[0]), int(e.lo[1]), int(e.lo[2])))
    return elements


def _demote_short_walls(ids: np.ndarray, kinds: np.ndarray, span: int) -> None:
    """A wall piece less than ``span`` high is not a wall (a run of specks, a sill left on its
    own): a proxy. (A short wall of full height, a partition stub, stays a wall.)"""
    for i, sl in enumerate(ndimage.find_objects(ids), start=1):
        if sl is not None and kinds[i] in (WALL_X, WALL_Y) and sl[0].stop - sl[0].start < span:
            kinds[i] = PROXY


def _piece_ids(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(int32 piece id per voxel, 0 = void: the face-connected pieces of each kind; the kind
    of each id, kinds[0] unused)."""
    ids = np.zeros(labels.shape, np.int32)
    kinds = [0]
    for kind in (SLAB, WALL_X, WALL_Y, PROXY):
        comps, n = ndimage.label(labels == kind, _FACES)
        inside = comps > 0
        ids[inside] = comps[inside] + (len(kinds) - 1)
        kinds += [kind] * n
    return ids, np.asarray(kinds)


def _absorb_small(ids: np.ndarray, min_voxels: int) -> None:
    """Join every piece of fewer than ``min_voxels`` voxels (the specks and bumps a detailed
    design carries) to the neighbouring piece it shares most faces with (then, for specks
    that touch others only along an edge or at a corner, most such contacts); chains of
    small pieces end in the one large piece they reach (each small piece names one
    neighbour, so a chain reaches at most one); small pieces that reach none stay small."""
    for touching in (False, True):
        sizes = np.bincount(ids.ravel())
        small = sizes < min_voxels
        small[0] = False
        if not small.any():
            return
        piece, other = _touch_pairs(ids, small) if touching else _face_pairs(ids)
        _join_to_neighbours(ids, sizes, small, piece, other)


def _touch_pairs(ids: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(id, the id across) for every voxel of the pieces ``which`` selects and each of its 26
    neighbours that belongs to another piece."""
    at = np.argwhere(which[ids])
    offsets = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)])
    near = (at[:, None, :] + offsets[None]).reshape(-1, 3)
    inside = ((near >= 0) & (near < np.array(ids.shape))).all(axis=1)
    here = np.repeat(ids[tuple(at.T)], len(offsets))[inside]
    there = ids[tuple(near[inside].T)]
    m = (there > 0) & (there != here)
    return here[m].astype(np.int64), there[m].astype(np.int64)


def _join_to_neighbours(ids: np.ndarray, sizes: np.ndarray, small: np.ndarray, piece: np.ndarray,
                        other: np.ndarray) -> None:
    """Relabel each small piece (and its chain) to the neighbour it has most contacts with."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(sizes)
    keep = small[piece]
    pairs, contacts = np.unique(piece[keep] * n + other[keep], return_counts=True)
    if not len(pairs):
        return
    src, dst = pairs // n, pairs % n
    order = np.lexsort((-contacts, src))                     # per piece, the most contacts first
    first = order[np.r_[True, src[order][1:] != src[order][:-1]]]
    graph = coo_matrix((np.ones(len(first)), (src[first], dst[first])), shape=(n, n))
    _, group = connected_components(graph, directed=False)
    by_size = np.lexsort((sizes, group))                     # per group, the largest last
    last = by_size[np.r_[group[by_size][1:] != group[by_size][:-1], True]]
    rep = np.zeros(group.max() + 1, np.int64)
    rep[group[last]] = last
    mapping = rep[group].astype(ids.dtype)
    mapping[0] = 0
    ids[...] = mapping[ids]


def _group_proxies(ids: np.ndarray, kinds: np.ndarray) -> np.ndarray:
    """Proxy pieces at most two voxels apart become one (a stair's treads, a roof's steps):
    their voxels get new ids after the others; returns the extended kinds."""
    proxy = np.isin(ids, np.flatnonzero(kinds == PROXY))
    if not proxy.any():
        return kinds
    grouped, n = ndimage.label(ndimage.binary_dilation(proxy, _ALL), _ALL)
    ids[proxy] = grouped[proxy] + (len(kinds) - 1)
    return np.concatenate([kinds, np.full(n, PROXY)])


def storeys(elements: list[Element], pitch_m: float, cfg: SplitConfig = SplitConfig()) -> list[Storey]:
    """Storey bases from the slab levels (each slab's ``base``): a level counts when its slabs
    cover at least ``min_storey_area_m2`` and ``min_storey_share`` of the largest level's
    area; levels within ``storey_gap_m`` above a kept one merge into it; the lowest mass is
    always a storey's base (a house may stand on walls)."""
    if not elements:
        return []
    bottom = min(int(e.lo[0]) for e in elements)
    area: dict[int, int] = {}
    for e in elements:
        if e.kind == "slab":
            area[e.base] = area.get(e.base, 0) + _footprint(e)
    big = max(area.values(), default=0)
    min_cells = max(cfg.min_storey_area_m2 / pitch_m ** 2, cfg.min_storey_share * big)
    levels = sorted({z for z, a in area.items() if a >= min_cells} | {bottom})
    gap = cfg.storey_gap_m / pitch_m
    kept: list[int] = []
    for z in levels:
        if not kept or z - kept[-1] >= gap:
            kept.append(z)
    return [Storey(i, z, z * pitch_m) for i, z in enumerate(kept)]


def storey_of(element: Element, levels: list[Storey]) -> Storey:
    """The highest storey whose base is at or below the element's base."""
    z = element.base
    return max((s for s in levels if s.level <= z), key=lambda s: s.level, default=levels[0])


def _footprint(e: Element) -> int:
    """Grid cells (x, y) the element covers."""
    b = e.boxes
    cells = np.zeros((int(b[:, 4].max() - b[:, 1].min()), int(b[:, 5].max() - b[:, 2].min())), bool)
    for _, y0, x0, _, y1, x1 in b - np.array([0, b[:, 1].min(), b[:, 2].min()] * 2):
        cells[y0:y1, x0:x1] = True
    return int(cells.sum())
