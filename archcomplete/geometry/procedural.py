"""Procedural houses: the embedded default dataset when no house files are at hand.

Each house is laid out on a grid of cells 2.8-6 m wide (rooms of about that size), with a
footprint that is a rectangle, an L, a U, a T or a courtyard; one to three storeys of
2.6-3.2 m, sometimes a basement; upper storeys that step back (terraces) or cantilever into
a notch; exterior walls 0.2-0.4 m thick with windows and a front door cut into them;
0.10 m partitions with doors between rooms; floor slabs with stair holes and the odd
double-height void; straight or half-turn stairs of ~0.17 m rise; a flat, gable, shed or
hip roof with gable walls and a ceiling below it, so the attic stays a void; a ground slab
around it all. Dimensions follow DESIGN.md §6 (measured on real IFC houses).

Every part is a closed solid (boxes, extrusions, and manifold booleans) named so that the
default label rules read its label back: ``wall_exterior_s0``, ``partition_s1_03``,
``door_front``, ``window_s0_02``, ``slab_s1``, ``stair_s0``, ``roof_gable_0``,
``railing_s1_00``, ``ground_terrain``. A house is a pure function of (seed, index).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import shapely.geometry as sg
import shapely.ops
import trimesh

from archcomplete.files import listed_names, make_folder, write_bytes_atomic, write_text_atomic
from archcomplete.geometry.part import Part
from archcomplete.geometry.units import Z_UP_TO_Y_UP

FOOTPRINTS = ("rect", "L", "U", "T", "courtyard")
ROOFS = ("flat", "gable", "shed", "hip")
DOOR_W, DOOR_H = 1.0, 2.15
PARTITION_T = 0.10
PANEL_T = 0.06      # door leaves and window panes, set in the middle of the opening
RISE, GOING = 0.17, 0.28


@dataclass
class HouseSpec:
    """What was drawn for one house (written to the manifest)."""

    seed: int
    index: int
    footprint: str
    storeys: int
    basement: bool
    roof: str
    cell_widths_x: list[float]
    cell_widths_y: list[float]
    storey_heights: list[float]
    wall_thickness: float
    floor_levels_m: list[float] = field(default_factory=list)  # top of each storey's slab
    extent_m: list[float] = field(default_factory=list)
    faces: int = 0


def _rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(index), 0xA5C0])


def _r(x: float, step: float = 0.05) -> float:
    """Round to the nearest 5 cm, as a modeller would."""
    return float(np.round(x / step) * step)


_UNIT_BOX = trimesh.creation.box()  # outward-facing unit cube about the origin


def _box(x0, y0, z0, x1, y1, z1) -> trimesh.Trimesh:
    """An axis-aligned closed box (built from a template: houses need about a hundred)."""
    lo, hi = np.array([x0, y0, z0], float), np.array([x1, y1, z1], float)
    verts = (lo + hi) / 2 + np.asarray(_UNIT_BOX.vertices) * (hi - lo)
    return trimesh.Trimesh(verts, np.asarray(_UNIT_BOX.faces), process=False)


def _extrude(poly, z0: float, z1: float) -> trimesh.Trimesh | None:
    """Extrude a shapely (multi)polygon between two heights; None if it is empty.

    manifold3d's CrossSection, not trimesh's extrude_polygon: footprints of joined cells
    give rings that touch at a vertex, which a plain triangulation turns into a
    non-manifold edge; manifold's output is always a closed volume.
    """
    import manifold3d as m3

    polys = [p for p in getattr(poly, "geoms", [poly]) if p.area > 1e-6]
    if not polys:
        return None
    rings = []
    for p in polys:
        rings.append(np.asarray(p.exterior.coords)[:-1])
        rings.extend(np.asarray(r.coords)[:-1] for r in p.interiors)
    # even-odd: a ring inside a ring is a hole
    solid = m3.CrossSection.even_odd(rings).extrude(z1 - z0).to_mesh()
    # process=False keeps manifold's topology (a vertex where two rings touch stays two)
    mesh = trimesh.Trimesh(solid.vert_properties[:, :3].astype(np.float64), solid.tri_verts, process=False)
    mesh.apply_translation([0, 0, z0])
    return mesh


def _cut(solid: trimesh.Trimesh, holes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    if not holes:
        return solid
    return trimesh.boolean.difference([solid, *holes], engine="manifold")


class _Layout:
    """The cell grid and the footprint of each storey."""

    def __init__(self, rng: np.random.Generator):
        self.nx = int(rng.integers(2, 5))
        self.ny = int(rng.integers(2, 5))
        self.wx = [_r(rng.uniform(2.8, 6.0)) for _ in range(self.nx)]
        self.wy = [_r(rng.uniform(2.8, 6.0)) for _ in range(self.ny)]
        self.xs = np.concatenate([[0.0], np.cumsum(self.wx)])
        self.ys = np.concatenate([[0.0], np.cumsum(self.wy)])
        choices = [f for f in FOOTPRINTS if self._allowed(f)]
        self.footprint = str(rng.choice(choices))
        self.base = self._shape(self.footprint, rng)

    def _allowed(self, shape: str) -> bool:
        return {"rect": True, "L": True, "U": self.nx >= 3, "T": self.nx >= 3,
                "courtyard": self.nx >= 3 and self.ny >= 3}[shape]

    def _shape(self, shape: str, rng) -> np.ndarray:
        m = np.ones((self.ny, self.nx), dtype=bool)  # [j, i]
        if shape == "L":
            ci = int(rng.integers(1, self.nx)); cj = int(rng.integers(1, self.ny))
            m[cj:, ci:] = False
        elif shape == "U":
            m[max(1, self.ny // 2):, 1:self.nx - 1] = False
        elif shape == "T":
            m[:1, :1] = False
            m[:1, -1:] = False
        elif shape == "courtyard":
            m[1:self.ny - 1, 1:self.nx - 1] = False
        return m

    def cell(self, i: int, j: int):
        return sg.box(self.xs[i], self.ys[j], self.xs[i + 1], self.ys[j + 1])

    def polygon(self, mask: np.ndarray):
        cells = [self.cell(i, j) for j, i in zip(*np.nonzero(mask))]
        return shapely.ops.unary_union(cells).buffer(0)

    def boundary_runs(self, mask: np.ndarray):
        """Exterior edges as (x0, y0, x1, y1, inward normal) runs, collinear cells merged."""
        runs = []
        ny, nx = mask.shape
        inside = lambda i, j: 0 <= i < nx and 0 <= j < ny and mask[j, i]  # noqa: E731
        for side, (di, dj) in (("S", (0, -1)), ("N", (0, 1)), ("W", (-1, 0)), ("E", (1, 0))):
            for line in range(ny if side in "SN" else nx):
                run = None
                for k in range(nx if side in "SN" else ny):
                    i, j = (k, line) if side in "SN" else (line, k)
                    edge = inside(i, j) and not inside(i + di, j + dj)
                    if edge:
                        if side in "SN":
                            y = self.ys[j] if side == "S" else self.ys[j + 1]
                            seg = [self.xs[i], y, self.xs[i + 1], y]
                        else:
                            x = self.xs[i] if side == "W" else self.xs[i + 1]
                            seg = [x, self.ys[j], x, self.ys[j + 1]]
                        if run is None:
                            run = seg
                        else:
                            run[2], run[3] = seg[2], seg[3]
                    elif run is not None:
                        runs.append((*run, (-di, -dj)))
                        run = None
                if run is not None:
                    runs.append((*run, (-di, -dj)))
        return runs

    def internal_edges(self, mask: np.ndarray):
        """Grid edges between two cells of the mask: (x0, y0, x1, y1) on the grid line."""
        edges = []
        ny, nx = mask.shape
        for j in range(ny):
            for i in range(nx):
                if not mask[j, i]:
                    continue
                if i + 1 < nx and mask[j, i + 1]:
                    edges.append((self.xs[i + 1], self.ys[j], self.xs[i + 1], self.ys[j + 1]))
                if j + 1 < ny and mask[j + 1, i]:
                    edges.append((self.xs[i], self.ys[j + 1], self.xs[i + 1], self.ys[j + 1]))
        return edges


def _storey_masks(lay: _Layout, storeys: int, rng) -> list[np.ndarray]:
    masks = [lay.base.copy()]
    for _ in range(1, storeys):
        m = masks[-1].copy()
        if rng.random() < 0.4 and m.sum() > 2:  # step back: a terrace below
            cand = [(j, i) for j, i in zip(*np.nonzero(m))]
            j, i = cand[int(rng.integers(len(cand)))]
            trial = m.copy(); trial[j, i] = False
            if _connected(trial):
                m = trial
        notch = [(j, i) for j, i in zip(*np.nonzero(~lay.base)) if _touches(m, j, i)]
        if notch and rng.random() < 0.3:  # cantilever over a notch of the footprint
            j, i = notch[int(rng.integers(len(notch)))]
            m[j, i] = True
        masks.append(m)
    return masks


def _touches(m: np.ndarray, j: int, i: int) -> bool:
    ny, nx = m.shape
    return any(0 <= j + dj < ny and 0 <= i + di < nx and m[j + dj, i + di]
               for dj, di in ((0, 1), (0, -1), (1, 0), (-1, 0)))


def _connected(m: np.ndarray) -> bool:
    from scipy.ndimage import label

    return m.any() and label(m)[1] == 1


def _openings_along(run, rng, t: float, z_floor: float, h: float, front_door: bool):
    """Door and window openings in one exterior wall run: (through-box, panel, label)."""
    x0, y0, x1, y1, (nx_, ny_) = run
    length = float(np.hypot(x1 - x0, y1 - y0))
    along = np.array([x1 - x0, y1 - y0]) / length
    inward = np.array([nx_, ny_], dtype=float)
    p0 = np.array([x0, y0])
    slots: list[tuple[float, float, float, float, str]] = []  # (a, b, z0, z1, label)
    margin = t + 0.4
    if front_door and length >= DOOR_W + 2 * margin:
        a = _r(rng.uniform(margin, length - margin - DOOR_W))
        slots.append((a, a + DOOR_W, z_floor, z_floor + DOOR_H, "door"))
    n_win = int(rng.integers(0, max(1, int(length // 2.5)) + 1))
    for _ in range(n_win * 3):
        if sum(s[4] == "window" for s in slots) >= n_win:
            break
        room = length - 2 * margin
        if room < 0.8:
            break
        w = min(_r(rng.uniform(0.8, min(2.2, room))), np.floor(room / 0.05) * 0.05)
        hgt = _r(rng.uniform(0.8, min(2.2, h - 0.6)))
        sill = _r(rng.uniform(0.3, max(0.3, h - 0.3 - hgt)))
        a = _r(rng.uniform(margin, max(margin, length - margin - w)))  # max: w may round up past room
        if all(a + w + 0.4 <= s[0] or a >= s[1] + 0.4 for s in slots):
            slots.append((a, a + w, z_floor + sill, z_floor + sill + hgt, "window"))
    out = []
    for a, b, z0, z1, label in slots:
        ca, cb = p0 + along * a, p0 + along * b
        hole = _slab_box(ca, cb, inward, -0.05, t + 0.05, z0, z1)
        panel = _slab_box(ca, cb, inward, (t - PANEL_T) / 2, (t + PANEL_T) / 2, z0, z1)
        out.append((hole, panel, label))
    return out


def _slab_box(ca, cb, inward, d0: float, d1: float, z0: float, z1: float) -> trimesh.Trimesh:
    """Axis-aligned box spanning ca..cb along a wall line, d0..d1 inward from it."""
    q = np.array([ca + inward * d0, ca + inward * d1, cb + inward * d0, cb + inward * d1])
    lo, hi = q.min(axis=0), q.max(axis=0)
    return _box(lo[0], lo[1], z0, hi[0], hi[1], z1)


def _stair(lay: _Layout, mask_lo, mask_hi, z0: float, z1: float, rng, taken: set):
    """A straight or half-turn stair from z0 to z1 in a cell both storeys share.
    Returns (mesh, hole polygon in the upper slab, cell) or None if no cell fits."""
    cells = [(j, i) for j, i in zip(*np.nonzero(mask_lo & mask_hi)) if (j, i) not in taken]
    if not cells:
        return None
    areas = [lay.wx[i] * lay.wy[j] for j, i in cells]
    j, i = cells[int(np.argmax(areas))]
    cx0, cy0, cx1, cy1 = lay.xs[i], lay.ys[j], lay.xs[i + 1], lay.ys[j + 1]
    along_x = (cx1 - cx0) >= (cy1 - cy0)
    L = (cx1 - cx0) if along_x else (cy1 - cy0)
    n = max(2, int(round((z1 - z0) / RISE)))
    rise = (z1 - z0) / n
    width = 1.0
    inset = 0.45  # clear of the walls around the cell
    boxes = []
    if (n - 1) * GOING <= L - 2 * inset:  # one straight flight
        going = GOING
        flights = [(0, n, 0.0, +1)]
    else:  # half-turn: two flights side by side and a landing
        landing = 1.0
        n1 = n // 2
        going = min(GOING, (L - 2 * inset - landing) / max(1, n1 - 1))
        flights = [(0, n1, 0.0, +1), (n1, n, width + 0.1, -1)]
    s0 = inset
    for f_start, f_end, offset, direction in flights:
        for k in range(f_start, f_end):
            step = k - f_start
            a = s0 + step * going if direction > 0 else s0 + (n // 2 - 1) * going - step * going
            top = z0 + (k + 1) * rise
            boxes.append(((a, a + going), (inset + offset, inset + offset + width),
                          (max(z0, top - 0.35), top)))
    if len(flights) == 2:  # the landing joins the flights at mid height
        a = s0 + (n // 2 - 1) * going + going
        top = z0 + (n // 2) * rise
        boxes.append(((a, a + 1.0), (inset, inset + 2 * width + 0.1), (top - 0.2, top)))
    meshes, footprint = [], []
    for (a0, a1), (b0, b1), (zb, zt) in boxes:
        if along_x:
            x0_, x1_, y0_, y1_ = cx0 + a0, cx0 + a1, cy0 + b0, cy0 + b1
        else:
            x0_, x1_, y0_, y1_ = cx0 + b0, cx0 + b1, cy0 + a0, cy0 + a1
        meshes.append(_box(x0_, y0_, zb, x1_, y1_, zt))
        footprint.append(sg.box(x0_, y0_, x1_, y1_))
    hole = shapely.ops.unary_union(footprint).envelope.buffer(0.1, join_style="mitre")
    taken.add((j, i))
    return trimesh.util.concatenate(meshes), hole, (j, i)


def _roof(lay: _Layout, mask, kind: str, z: float, t_wall: float, rng, parts: list):
    """Roof parts over the storey mask, eaves at height z."""
    poly = lay.polygon(mask)
    thick = _r(rng.uniform(0.25, 0.35))
    if kind == "flat":
        ring = poly.difference(poly.buffer(-0.2, join_style="mitre"))
        parapet = _extrude(ring, z, z + _r(rng.uniform(0.4, 1.0)))
        if parapet is not None:
            parts.append(Part(parapet, "roof", "roof_parapet"))
        return
    overhang = _r(rng.uniform(0.2, 0.6))
    pitch = np.radians(rng.uniform(25, 45)) if kind != "shed" else np.radians(rng.uniform(10, 20))
    for r_i, rect in enumerate(_rectangles(mask)):
        x0, y0, x1, y1 = lay.xs[rect[0]], lay.ys[rect[1]], lay.xs[rect[2]], lay.ys[rect[3]]
        along_x = (x1 - x0) >= (y1 - y0)
        ex0, ey0, ex1, ey1 = x0 - overhang, y0 - overhang, x1 + overhang, y1 + overhang
        span = (ey1 - ey0) if along_x else (ex1 - ex0)
        rise = (span / 2 if kind != "shed" else span) * np.tan(pitch)
        eave = [[ex0, ey0, z], [ex1, ey0, z], [ex1, ey1, z], [ex0, ey1, z]]
        if kind == "gable":
            ridge = ([[ex0, (ey0 + ey1) / 2, z + rise], [ex1, (ey0 + ey1) / 2, z + rise]] if along_x
                     else [[(ex0 + ex1) / 2, ey0, z + rise], [(ex0 + ex1) / 2, ey1, z + rise]])
        elif kind == "hip":
            h = span / 2
            ridge = ([[ex0 + h, (ey0 + ey1) / 2, z + rise], [ex1 - h, (ey0 + ey1) / 2, z + rise]] if along_x
                     else [[(ex0 + ex1) / 2, ey0 + h, z + rise], [(ex0 + ex1) / 2, ey1 - h, z + rise]])
        else:  # shed: the high edge on one long side
            ridge = ([[ex0, ey1, z + rise], [ex1, ey1, z + rise]] if along_x
                     else [[ex1, ey0, z + rise], [ex1, ey1, z + rise]])
        outer = trimesh.convex.convex_hull(np.array(eave + ridge))
        lowered = outer.copy()
        lowered.apply_translation([0, 0, -thick / np.cos(pitch)])
        shell = trimesh.boolean.difference([outer, lowered], engine="manifold")
        parts.append(Part(shell, "roof", f"roof_{kind}_{r_i}"))
        if kind in ("gable", "shed"):  # close the attic's ends under the roof
            inner = trimesh.convex.convex_hull(np.array(eave + ridge))
            for e_i, (a0, a1) in enumerate(((x0, x0 + t_wall), (x1 - t_wall, x1)) if along_x
                                          else ((y0, y0 + t_wall), (y1 - t_wall, y1))):
                clip = (_box(a0, y0, z - 0.01, a1, y1, z + rise + 1) if along_x
                        else _box(x0, a0, z - 0.01, x1, a1, z + rise + 1))
                end = trimesh.boolean.intersection([inner, clip], engine="manifold")
                if len(end.faces):
                    parts.append(Part(end, "wall", f"wall_gable_{r_i}_{e_i}"))


def _rectangles(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Greedy cover of the mask by rectangles of cells: (i0, j0, i1, j1), exclusive ends."""
    left = mask.copy()
    rects = []
    ny, nx = mask.shape
    while left.any():
        j, i = map(int, np.argwhere(left)[0])
        i1 = i
        while i1 < nx and left[j, i1]:
            i1 += 1
        j1 = j + 1
        while j1 < ny and left[j1, i:i1].all():
            j1 += 1
        left[j:j1, i:i1] = False
        rects.append((i, j, i1, j1))
    return rects


def generate_house(seed: int, index: int = 0) -> tuple[list[Part], HouseSpec]:
    """One procedural house as Z-up parts in metres, and what was drawn."""
    rng = _rng(seed, index)
    lay = _Layout(rng)
    storeys = int(rng.choice([1, 2, 3], p=[0.3, 0.45, 0.25]))
    basement = bool(rng.random() < 0.25)
    roof_kind = str(rng.choice(ROOFS))
    t_wall = _r(rng.uniform(0.2, 0.4))
    t_slab = _r(rng.uniform(0.2, 0.3))
    plinth = _r(rng.uniform(0.15, 0.45))
    heights = [_r(rng.uniform(2.6, 3.2)) for _ in range(storeys + basement)]

    masks = _storey_masks(lay, storeys, rng)
    if basement:
        masks = [lay.base.copy()] + masks
    floors = [plinth - (heights[0] if basement else 0.0)]
    for h in heights[:-1]:
        floors.append(floors[-1] + h)
    labels = [f"s{k - basement}" if k >= basement else "b1" for k in range(len(masks))]

    parts: list[Part] = []
    taken: set = set()
    stair_holes: dict[int, object] = {}
    for k in range(len(masks) - 1):
        st = _stair(lay, masks[k], masks[k + 1], floors[k], floors[k + 1], rng, taken)
        if st is not None:
            mesh, hole, _ = st
            parts.append(Part(mesh, "stair", f"stair_{labels[k]}"))
            stair_holes[k + 1] = hole

    # storey by storey, in the order the random draws were made: slab, exterior walls,
    # partitions, terrace railings
    for k, mask in enumerate(masks):
        z0, h = floors[k], heights[k]
        below = masks[k - 1] if k else np.zeros_like(mask)
        parts += _floor_slab(lay, mask, below, k, stair_holes, taken, z0, t_slab, labels[k], rng)
        parts += _exterior_walls(lay, mask, z0, h, t_wall, t_slab, labels[k], rng)
        parts += _partitions(lay, mask, z0, h, labels[k], rng)
        if k > 0:
            parts += _terrace_railings(lay, mask, below, z0, labels[k])

    top = len(masks) - 1
    z_top = floors[top] + heights[top]
    ceiling = _extrude(lay.polygon(masks[top]), z_top - t_slab, z_top)
    parts.append(Part(ceiling, "slab", "slab_ceiling"))
    _roof(lay, masks[top], roof_kind, z_top, t_wall, rng, parts)

    # the ground: a site around the house, cut around the basement
    site = lay.polygon(lay.base).envelope.buffer(_r(rng.uniform(2.0, 5.0)), join_style="mitre")
    if basement:
        site = site.difference(lay.polygon(masks[0]))
    parts.append(Part(_extrude(site, -0.3, 0.0), "ground", "ground_terrain"))

    lo = np.min([p.mesh.bounds[0] for p in parts if p.label != "ground"], axis=0)
    hi = np.max([p.mesh.bounds[1] for p in parts if p.label != "ground"], axis=0)
    spec = HouseSpec(seed, index, lay.footprint, storeys, basement, roof_kind, lay.wx, lay.wy,
                     heights, t_wall, floor_levels_m=[round(f, 3) for f in floors],
                     extent_m=[round(float(v), 3) for v in hi - lo], faces=sum(p.faces for p in parts))
    return parts, spec


def _floor_slab(lay: _Layout, mask, below, k: int, stair_holes: dict, taken: set, z0: float, t_slab: float,
                label: str, rng) -> list[Part]:
    """A storey's floor slab: its footprint and the roof of what is below it, less the stair's
    hole, sometimes less a double-height room."""
    slab_poly = lay.polygon(mask | below)
    if k in stair_holes:
        slab_poly = slab_poly.difference(stair_holes[k])
    if k > 0 and rng.random() < 0.2:  # a double-height room
        shared = [(j, i) for j, i in zip(*np.nonzero(mask & below)) if (j, i) not in taken]
        if len(shared) > 1:
            j, i = shared[int(rng.integers(len(shared)))]
            slab_poly = slab_poly.difference(lay.cell(i, j))
            taken.add((j, i))
    slab = _extrude(slab_poly, z0 - t_slab, z0)
    return [Part(slab, "slab", f"slab_{label}")] if slab is not None else []


def _exterior_walls(lay: _Layout, mask, z0: float, h: float, t_wall: float, t_slab: float, label: str,
                    rng) -> list[Part]:
    """A storey's exterior walls with their openings cut, and the door and window panels."""
    poly = lay.polygon(mask)
    ring = poly.difference(poly.buffer(-t_wall, join_style="mitre"))
    holes, panels = [], []
    runs = lay.boundary_runs(mask)
    door_run = int(rng.integers(len(runs))) if label == "s0" else -1
    for r_i, run in enumerate(runs):
        for hole, panel, kind in _openings_along(run, rng, t_wall, z0, h, r_i == door_run):
            holes.append(hole)
            panels.append((panel, kind))
    walls = _extrude(ring, z0 - t_slab, z0 + h)
    out = [Part(_cut(walls, holes), "wall", f"wall_exterior_{label}")]
    for p_i, (panel, kind) in enumerate(panels):
        name = "door_front" if kind == "door" else f"window_{label}_{p_i:02d}"
        out.append(Part(panel, kind, name))
    return out


def _partitions(lay: _Layout, mask, z0: float, h: float, label: str, rng) -> list[Part]:
    """Interior partitions on most grid edges of a storey, each with a door."""
    out = []
    for e_i, (x0, y0, x1, y1) in enumerate(lay.internal_edges(mask)):
        if rng.random() > 0.75:
            continue
        length = float(np.hypot(x1 - x0, y1 - y0))
        horizontal = y0 == y1
        a = _r(rng.uniform(0.5, max(0.5, length - 0.5 - 0.9)))
        # three boxes around the door opening: left of it, right of it, above it
        spans = [(0.0, a, 0.0, h), (a + 0.9, length, 0.0, h), (a, a + 0.9, 2.1, h)]
        t2 = PARTITION_T / 2
        pieces = []
        for u0, u1, w0, w1 in spans:
            if u1 <= u0:
                continue
            if horizontal:
                pieces.append(_box(x0 + u0, y0 - t2, z0 + w0, x0 + u1, y0 + t2, z0 + w1))
            else:
                pieces.append(_box(x0 - t2, y0 + u0, z0 + w0, x0 + t2, y0 + u1, z0 + w1))
        if horizontal:
            leaf = _box(x0 + a, y0 - 0.025, z0, x0 + a + 0.9, y0 + 0.025, z0 + 2.1)
        else:
            leaf = _box(x0 - 0.025, y0 + a, z0, x0 + 0.025, y0 + a + 0.9, z0 + 2.1)
        out.append(Part(trimesh.util.concatenate(pieces), "wall", f"partition_{label}_{e_i:02d}"))
        out.append(Part(leaf, "door", f"door_{label}_{e_i:02d}"))
    return out


def _terrace_railings(lay: _Layout, mask, below, z0: float, label: str) -> list[Part]:
    """Railings where a storey steps back from the one below (not along its own walls)."""
    out = []
    poly = lay.polygon(mask)
    for t_i, run in enumerate(lay.boundary_runs(below & ~mask)):
        x0, y0, x1, y1, (nx_, ny_) = run
        if poly.buffer(0.01).contains(sg.LineString([(x0, y0), (x1, y1)])):
            continue  # this edge is the wall of the storey itself
        d0, d1 = 0.0, 0.05
        lo = np.min([[x0 + nx_ * d0, y0 + ny_ * d0], [x1 + nx_ * d1, y1 + ny_ * d1]], axis=0)
        hi = np.max([[x0 + nx_ * d0, y0 + ny_ * d0], [x1 + nx_ * d1, y1 + ny_ * d1]], axis=0)
        out.append(Part(_box(lo[0], lo[1], z0, hi[0], hi[1], z0 + 1.0), "railing", f"railing_{label}_{t_i:02d}"))
    return out


def parts_to_glb(parts: list[Part]) -> bytes:
    """A GLB with one named node per part, converted to glTF's Y-up."""
    scene = trimesh.Scene()
    for p in parts:
        mesh = p.mesh.copy()
        mesh.apply_transform(Z_UP_TO_Y_UP)
        scene.add_geometry(mesh, geom_name=p.name, node_name=p.name)
    return scene.export(file_type="glb")


MANIFEST = "houses.json"


def generate_houses(n: int, seed: int, out: Path, progress=None) -> list[Path]:
    """Write ``n`` houses as ``house_SSSS_IIII.glb`` and a ``houses.json`` manifest. The houses
    an earlier run wrote into ``out`` (those its manifest lists) are replaced, so the folder
    holds the houses its manifest describes: a data build of it takes those and no others."""
    out = Path(out)
    make_folder(out)
    earlier = {x for x in listed_names(out / MANIFEST, "file") if x.startswith("house_") and x.endswith(".glb")}
    paths, specs = [], []
    for i in range(n):
        parts, spec = generate_house(seed, i)
        path = out / f"house_{seed:04d}_{i:04d}.glb"
        write_bytes_atomic(path, parts_to_glb(parts))
        paths.append(path)
        specs.append(asdict(spec) | {"file": path.name})
        if progress is not None:
            progress(i + 1)
    write_text_atomic(out / MANIFEST, json.dumps(specs, indent=1))
    for name in earlier - {p.name for p in paths}:    # after the manifest: an interrupted run keeps the old set
        (out / name).unlink(missing_ok=True)
    return paths
