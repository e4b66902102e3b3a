"""Numba kernels of the solid voxeliser, written by hand because no library does both rules
at once, at this speed, over columns (trimesh's ``contains`` tests points one by one and
its ``voxelized`` fills rooms solid).

Coordinates are in voxel units of the target grid: voxel (i, j, k) is the closed cube
[i, i+1] x [j, j+1] x [k, k+1], its centre (i+.5, j+.5, k+.5); arrays are [z, y, x].

* ``accumulate_winding`` - the centre rule. For every triangle whose xy-projection covers a
  column's centre (a half-open rule: the centre is nudged by (eps, eps^2), so each centre
  lies in exactly one triangle of a watertight projection), it adds the crossing's sign at
  the first voxel centre above the crossing; a cumulative sum over z then gives each
  centre's winding number. Edge functions are evaluated on canonically ordered endpoints,
  so the two triangles sharing an edge agree bit for bit.
* ``mark_touched`` - the surface rule: every voxel a triangle meets, by the
  separating-axis test, walking the columns of the triangle's dominant plane. Closed parts
  touch open voxel interiors (an axis-aligned box on grid planes gets exactly its own
  voxels); open parts touch closed cubes (a sheet on a grid plane marks both sides).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _edge_inside(ax, ay, bx, by, px, py):
    """Is p left of the oriented edge a->b, ties broken by the (eps, eps^2) nudge?"""
    if ax < bx or (ax == bx and ay < by):
        e = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    else:
        e = -((ax - bx) * (py - by) - (ay - by) * (px - bx))
    if e > 0.0:
        return True
    if e < 0.0:
        return False
    dx = ay - by  # d e / d px for the oriented edge
    if dx != 0.0:
        return dx > 0.0
    return bx > ax  # d e / d py


@njit(cache=True)
def accumulate_winding(tris, signs, w, ox, oy, oz):
    """Add each triangle's crossings into ``w[z, y, x]`` (a sub-grid at offset ox, oy, oz).

    ``tris`` (n, 3, 3) float64 [triangle, vertex, xyz]; ``signs`` (n,) int: the part's
    orientation (+1 outward, -1 inward, 0 not closed: skipped). After
    ``fill_from_winding`` (a cumulative sum over z), w > 0 inside a closed part.
    """
    nz, ny, nx = w.shape
    for t in range(tris.shape[0]):
        if signs[t] == 0:  # a triangle of an open part: surface rule only
            continue
        x0 = tris[t, 0, 0]; y0 = tris[t, 0, 1]; z0 = tris[t, 0, 2]
        x1 = tris[t, 1, 0]; y1 = tris[t, 1, 1]; z1 = tris[t, 1, 2]
        x2 = tris[t, 2, 0]; y2 = tris[t, 2, 1]; z2 = tris[t, 2, 2]
        area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
        if area == 0.0:
            continue
        s = signs[t]
        if area < 0.0:  # make it counter-clockwise seen from above; the normal points down
            x1, x2 = x2, x1
            y1, y2 = y2, y1
            z1, z2 = z2, z1
            s = -s
            area = -area
        i_lo = max(int(np.ceil(min(x0, x1, x2) - 0.5)), ox)
        i_hi = min(int(np.floor(max(x0, x1, x2) - 0.5)), ox + nx - 1)
        j_lo = max(int(np.ceil(min(y0, y1, y2) - 0.5)), oy)
        j_hi = min(int(np.floor(max(y0, y1, y2) - 0.5)), oy + ny - 1)
        for j in range(j_lo, j_hi + 1):
            py = j + 0.5
            for i in range(i_lo, i_hi + 1):
                px = i + 0.5
                if not (_edge_inside(x0, y0, x1, y1, px, py)
                        and _edge_inside(x1, y1, x2, y2, px, py)
                        and _edge_inside(x2, y2, x0, y0, px, py)):
                    continue
                l0 = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
                l1 = (x0 - x2) * (py - y2) - (y0 - y2) * (px - x2)
                l2 = area - l0 - l1
                zc = (l0 * z0 + l1 * z1 + l2 * z2) / area
                k = int(np.floor(zc - 0.5)) + 1 - oz  # first centre strictly above
                if k >= nz:
                    continue
                if k < 0:
                    k = 0
                w[k, j - oy, i - ox] -= s


@njit(cache=True, inline="always")
def _separated(p0, p1, p2, r, strict):
    if r == 0.0:  # a null axis (edge parallel to a box axis) separates nothing
        return False
    lo = min(p0, p1, p2)
    hi = max(p0, p1, p2)
    if strict:
        return lo >= r or hi <= -r
    return lo > r or hi < -r


@njit(cache=True)
def _tri_box_overlap(cx, cy, cz, v, strict):
    """Separating-axis test of a triangle (3x3, xyz) against the cube of half-size 1/2
    centred at (cx, cy, cz): its open interior if ``strict``, else the closed cube."""
    h = 0.5
    ax = v[0, 0] - cx; ay = v[0, 1] - cy; az = v[0, 2] - cz
    bx = v[1, 0] - cx; by = v[1, 1] - cy; bz = v[1, 2] - cz
    qx = v[2, 0] - cx; qy = v[2, 1] - cy; qz = v[2, 2] - cz
    if _separated(ax, bx, qx, h, strict) or _separated(ay, by, qy, h, strict) \
            or _separated(az, bz, qz, h, strict):
        return False
    # the nine edge x axis products
    ex0 = bx - ax; ey0 = by - ay; ez0 = bz - az
    ex1 = qx - bx; ey1 = qy - by; ez1 = qz - bz
    ex2 = ax - qx; ey2 = ay - qy; ez2 = az - qz
    for e in range(3):
        if e == 0:
            ex = ex0; ey = ey0; ez = ez0
        elif e == 1:
            ex = ex1; ey = ey1; ez = ez1
        else:
            ex = ex2; ey = ey2; ez = ez2
        # axis = e x X = (0, ez, -ey)
        r = h * (abs(ez) + abs(ey))
        if _separated(ez * ay - ey * az, ez * by - ey * bz, ez * qy - ey * qz, r, strict):
            return False
        # axis = e x Y = (-ez, 0, ex)
        r = h * (abs(ez) + abs(ex))
        if _separated(-ez * ax + ex * az, -ez * bx + ex * bz, -ez * qx + ex * qz, r, strict):
            return False
        # axis = e x Z = (ey, -ex, 0)
        r = h * (abs(ey) + abs(ex))
        if _separated(ey * ax - ex * ay, ey * bx - ex * by, ey * qx - ex * qy, r, strict):
            return False
    # the triangle's plane
    nx = ey0 * ez1 - ez0 * ey1
    ny = ez0 * ex1 - ex0 * ez1
    nz = ex0 * ey1 - ey0 * ex1
    d = nx * ax + ny * ay + nz * az
    r = h * (abs(nx) + abs(ny) + abs(nz))
    if strict:
        return abs(d) < r
    return abs(d) <= r


@njit(cache=True, inline="always")
def _column_misses(v, a, b, ca, cb):
    """Does the triangle's projection on the (a, b) plane miss the column's square around
    (ca, cb)? The edge axes of this test are three of the separating axes of the 3D test,
    checked with a margin, so it only skips columns that the 3D test would reject anyway."""
    eps = 1e-9
    for e in range(3):
        f = (e + 1) % 3
        ea = v[f, a] - v[e, a]
        eb = v[f, b] - v[e, b]
        r = 0.5 * (abs(ea) + abs(eb)) + eps
        p0 = -eb * (v[0, a] - ca) + ea * (v[0, b] - cb)
        p1 = -eb * (v[1, a] - ca) + ea * (v[1, b] - cb)
        p2 = -eb * (v[2, a] - ca) + ea * (v[2, b] - cb)
        if min(p0, p1, p2) > r or max(p0, p1, p2) < -r:
            return True
    return False


@njit(cache=True)
def mark_touched(tris, strict, occ):  # noqa: C901  (a numba kernel: one loop nest, no calls)
    """Set ``occ[z, y, x]`` for every voxel a triangle touches: its open interior where
    ``strict[t]`` (triangles of closed parts, whose solid side the centre rule fills), its
    closed cube otherwise (so an open sheet lying on a grid plane is never lost)."""
    size = np.array([occ.shape[2], occ.shape[1], occ.shape[0]])  # x, y, z
    v = np.empty((3, 3))
    n = np.empty(3)
    lo = np.empty(3)
    hi = np.empty(3)
    idx = np.empty(3, dtype=np.int64)
    for t in range(tris.shape[0]):
        for a in range(3):
            for c in range(3):
                v[a, c] = tris[t, a, c]
        inside_one = True
        for c in range(3):
            lo[c] = min(v[0, c], v[1, c], v[2, c])
            hi[c] = max(v[0, c], v[1, c], v[2, c])
            cell = np.floor(lo[c])
            if not (cell < lo[c] and hi[c] < cell + 1.0 and 0.0 <= cell < size[c]):
                inside_one = False
        if inside_one:  # a small triangle strictly inside one voxel touches only that voxel
            occ[int(lo[2]), int(lo[1]), int(lo[0])] = True
            continue
        e1x = v[1, 0] - v[0, 0]; e1y = v[1, 1] - v[0, 1]; e1z = v[1, 2] - v[0, 2]
        e2x = v[2, 0] - v[0, 0]; e2y = v[2, 1] - v[0, 1]; e2z = v[2, 2] - v[0, 2]
        n[0] = e1y * e2z - e1z * e2y
        n[1] = e1z * e2x - e1x * e2z
        n[2] = e1x * e2y - e1y * e2x
        if n[0] == 0.0 and n[1] == 0.0 and n[2] == 0.0:
            continue  # degenerate: no area to touch anything
        d = 0
        if abs(n[1]) > abs(n[d]):
            d = 1
        if abs(n[2]) > abs(n[d]):
            d = 2
        a = (d + 1) % 3
        b = (d + 2) % 3
        ia0 = max(int(np.ceil(lo[a])) - 1, 0)
        ia1 = min(int(np.floor(hi[a])), size[a] - 1)
        ib0 = max(int(np.ceil(lo[b])) - 1, 0)
        ib1 = min(int(np.floor(hi[b])), size[b] - 1)
        # the plane: p_d = v0_d + ga (p_a - v0_a) + gb (p_b - v0_b)
        ga = -n[a] / n[d]
        gb = -n[b] / n[d]
        for ia in range(ia0, ia1 + 1):
            da0 = ga * (ia - v[0, a])
            da1 = ga * (ia + 1 - v[0, a])
            for ib in range(ib0, ib1 + 1):
                if _column_misses(v, a, b, ia + 0.5, ib + 0.5):
                    continue
                db0 = gb * (ib - v[0, b])
                db1 = gb * (ib + 1 - v[0, b])
                pmin = max(v[0, d] + min(da0, da1) + min(db0, db1), lo[d]) - 1e-9
                pmax = min(v[0, d] + max(da0, da1) + max(db0, db1), hi[d]) + 1e-9
                k0 = max(int(np.ceil(pmin)) - 1, 0)
                k1 = min(int(np.floor(pmax)), size[d] - 1)
                idx[a] = ia
                idx[b] = ib
                for k in range(k0, k1 + 1):
                    idx[d] = k
                    if occ[idx[2], idx[1], idx[0]]:
                        continue
                    if _tri_box_overlap(idx[0] + 0.5, idx[1] + 0.5, idx[2] + 0.5, v, strict[t]):
                        occ[idx[2], idx[1], idx[0]] = True


@njit(cache=True)
def to_voxel_units(x, origin, fine_pitch, scale):
    """((x - origin) * (1 / fine_pitch)) * (1 / scale), elementwise over the last axis (xyz).

    Every caller goes through here, so all resolutions of a house see the same 512-frame
    coordinates, scaled by an exact power of two; the map is monotone, so it also maps
    bounds onto bounds exactly."""
    inv_fine = 1.0 / fine_pitch
    inv_scale = 1.0 / scale
    flat = x.reshape(-1, 3)
    out = np.empty_like(flat)
    for t in range(flat.shape[0]):
        for c in range(3):
            out[t, c] = ((flat[t, c] - origin[c]) * inv_fine) * inv_scale
    return out.reshape(x.shape)


@njit(cache=True)
def fill_from_winding(w, occ, ox, oy, oz):
    """Cumulative sum of the crossings over z (in place) and ``occ |= winding > 0`` over
    the sub-grid at offset (ox, oy, oz)."""
    nz, ny, nx = w.shape
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
                if k:
                    w[k, j, i] += w[k - 1, j, i]
                if w[k, j, i] > 0:
                    occ[oz + k, oy + j, ox + i] = True


@njit(cache=True)
def bounds(tris, signs):
    """Bounds (2, 3) of all triangles and (2, 3) of those with ``signs != 0``, in one pass."""
    b_all = np.empty((2, 3))
    b_sel = np.empty((2, 3))
    b_all[0] = np.inf; b_all[1] = -np.inf
    b_sel[0] = np.inf; b_sel[1] = -np.inf
    for t in range(tris.shape[0]):
        sel = signs[t] != 0
        for a in range(3):
            for c in range(3):
                x = tris[t, a, c]
                b_all[0, c] = min(b_all[0, c], x)
                b_all[1, c] = max(b_all[1, c], x)
                if sel:
                    b_sel[0, c] = min(b_sel[0, c], x)
                    b_sel[1, c] = max(b_sel[1, c], x)
    return b_all, b_sel


def or_pool(occ: np.ndarray, f: int) -> np.ndarray:
    """OR-pool a [z, y, x] bool grid by factor f: a coarse voxel is mass if any of its f^3
    fine voxels is. Along x, f consecutive bools are read as one f-byte word (f = 1, 2, 4,
    8, or a multiple of 8), which is what makes 512^3 -> 64^3 take milliseconds."""
    Z, Y, X = occ.shape
    if Z % f or Y % f or X % f:
        raise ValueError(f"grid {occ.shape} is not divisible by {f}")
    occ = np.ascontiguousarray(occ, dtype=np.bool_)
    if f in (1, 2, 4, 8):
        xred = occ.view(f"u{f}") != 0
    elif f % 8 == 0:
        xred = (occ.view("u8") != 0).reshape(Z, Y, X // f, f // 8).any(axis=3)
    else:
        xred = occ.reshape(Z, Y, X // f, f).any(axis=3)
    return xred.reshape(Z // f, f, Y // f, f, X // f).any(axis=(1, 3))
