"""The occupancy grid and the project's one frame.

Frame (used everywhere): NED metres, origin at the chart's south-west corner, x north (up
the image), y east (right), z depth positive down. Pixel (row r, col c) has its centre at
x = (H - r - 0.5) * res, y = (c + 0.5) * res, so the chart covers
x in [0, H * res] and y in [0, W * res].
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from maps.georef import Georef

FAR_M = 1.0e7
"""Clearance held by a chart with no land at all (metres)."""

# --- the clearance field -------------------------------------------------------------------
# Bilinear interpolation of a distance field between cell centres over-reads it wherever the
# field is convex: near every convex corner of the land (a cone; at the corner itself, the
# centre of an interpolation cell, the mean of the four nodes is 0.30 px for a true 0), and a
# little everywhere a corner is the nearest land. clearance_field() gives node values whose
# interpolant is provably below the true distance; the numbers below bound how much the
# interpolant of the exact distance can over-read inside one quarter of an interpolation cell
# (a half-pixel square, side h = 0.5 px, between a cell centre, a pixel corner and two edge
# midpoints), for a cone of apex c (a convex land corner: the only place the distance to a
# union of squares is curved the wrong way). They are measured by tests/test_maps.py
# (test_cone_overshoot_constants_bound_the_measured_overshoot) on a 1201 x 1201 sampling
# plus its Lipschitz margin.

CONE_APEX_PX = 0.148
"""Apex of the cone at the quarter's own pixel-corner vertex z0: over-read <=
CONE_APEX_PX * (1 - w_z0(p)) (w_z0 the bilinear weight of z0; 0.1464 px measured, the
first-order limit at the apex is h (1 - 1/sqrt 2))."""

CONE_NEAR_PX = (  # (|c - z0|^2 in px^2, over-read bound in px for every apex that far or farther)
    (1, 0.0476), (2, 0.0312), (4, 0.0224), (5, 0.0192), (8, 0.0151), (9, 0.0148),
    (10, 0.0138), (13, 0.0121), (16, 0.0114), (17, 0.0109), (18, 0.0106), (20, 0.0101),
    (25, 0.0095), (26, 0.0092), (29, 0.0087), (32, 0.0084), (34, 0.0082), (36, 0.0082))
"""Apex elsewhere, |c - z0| = r px: the largest measured over-read for any apex at least r
from z0 (sampled 1201 x 1201 for r <= 6 px, + 0.0025 px, more than the sampling margin),
and never below the far bound just beyond 6 px."""


def cone_far_px(r_px):
    """Over-read bound (px) for an apex r_px > 6 px from z0: (h^2 / 8)(sup f_xx + sup f_yy)
    for the cone f at distance m = 2 r - sqrt 2 half-pixels, the angle spread over the
    quarter adding at most 2.23 / m to sin^2 + cos^2 = 1."""
    m = 2.0 * np.asarray(r_px, dtype=float) - np.sqrt(2.0)
    return (1.0 + 2.23 / m) / (16.0 * m)


_CONE_NEAR_R2 = np.array([q for q, _ in CONE_NEAR_PX], dtype=float)
_CONE_NEAR_V = np.array([v for _, v in CONE_NEAR_PX], dtype=float)


def _cone_overshoot_bound(r_px: np.ndarray) -> np.ndarray:
    """Over-read bound (px) for the nearest convex corner other than z0 at r_px from z0."""
    r = np.asarray(r_px, dtype=float)
    k = np.searchsorted(_CONE_NEAR_R2, r * r - 1e-9, side="left")
    near = _CONE_NEAR_V[np.minimum(k, len(_CONE_NEAR_V) - 1)]
    return np.where(k < len(_CONE_NEAR_V), near, cone_far_px(np.maximum(r, 6.0)))


_BLOCK = 1 << 15
"""Elements per block of the element-wise passes below (a few hundred KB of float64: each
block stays in cache through all its passes; the arithmetic is the same element by
element, so the result does not depend on it)."""


def _distance_px(mask: np.ndarray, squares: bool = False):
    """Exact Euclidean distance (float64, grid steps) from every nonzero pixel of `mask` to
    the nearest zero one (OpenCV's exact transform, see :func:`_exact_float64`). With
    `squares`, also the int32 squared distance where it is recovered exactly (-1 where
    it is not, see there)."""
    d = cv2.distanceTransform(mask.astype(np.uint8, copy=False), cv2.DIST_L2,
                              cv2.DIST_MASK_PRECISE)
    return _exact_float64(d, squares=squares)


def _row_blocks(shape):
    rows = max(1, _BLOCK // max(1, shape[1]))
    return [slice(i, min(i + rows, shape[0])) for i in range(0, shape[0], rows)]


def _exact_float64(d: np.ndarray, scale: float = 1.0, squares: bool = False):
    """A lattice distance from OpenCV (float32) in float64 (times `scale`), exactly: the
    squared distance is an integer, recovered by rounding below 4e6 (2000 steps; checked
    against SciPy's float64 transform); farther, the float32 value less 4e-7 of it (a bound
    of its rounding). Computed in blocks of rows (each element the same operations).
    With `squares`, returns (distance, int32 squared distance, -1 where it is farther)."""
    out = np.empty(d.shape, np.float64)
    sq = np.empty(d.shape, np.int32) if squares else None
    for rows in _row_blocks(d.shape):
        o = out[rows]
        dd = d[rows]
        o[...] = dd
        np.multiply(o, o, out=o)
        np.rint(o, out=o)
        far = o >= 4.0e6
        if squares:
            sq[rows] = o
        np.sqrt(o, out=o)
        if far.any():
            o[far] = dd[far] * (1.0 - 4e-7)
            if squares:
                sq[rows][far] = -1
        if scale != 1.0:
            o *= scale
    return (out, sq) if squares else out


def _cone_bound_px(r_other: np.ndarray, sq: np.ndarray) -> np.ndarray:
    """The over-read bound of every corner from the distance to its nearest other convex
    corner: ``cone_far_px(max(r, 6))``, and :func:`_cone_overshoot_bound` where r <= 6 px.
    The distance is sqrt of the integer `sq` (>= 0) at almost every corner, so the bound is
    looked up in a table over those integers (the same arithmetic on the same value);
    where `sq` is -1 it is computed directly."""
    top = int(sq.max()) if sq.size else -1

    def bound(r):
        out = cone_far_px(np.maximum(r, 6.0))
        near = r <= 6.0 + 1e-9
        out[near] = _cone_overshoot_bound(r[near])
        return out

    table = bound(np.sqrt(np.arange(max(top, 0) + 1, dtype=float)))
    out = np.empty(r_other.shape, np.float64)
    for rows in _row_blocks(sq.shape):
        k = sq[rows]
        np.take(table, k, out=out[rows], mode="clip")
        far = k < 0
        if far.any():
            out[rows][far] = bound(r_other[rows][far])
    return out


def _l1_envelope(v: np.ndarray) -> np.ndarray:
    """The largest field below `v` whose axis neighbours differ by at most 1 (grid units):
    min over nodes k of v_k + |i - i_k| + |j - j_k|, separable, by cumulative minima (down
    the columns a row at a time: NumPy's accumulate along axis 0 strides through memory;
    the minima are exact, the same in any order)."""
    out = v
    for axis in (0, 1):
        n = out.shape[axis]
        idx = np.arange(n, dtype=float).reshape((-1, 1) if axis == 0 else (1, -1))
        if axis == 0:
            fwd = out - idx
            for i in range(1, n):
                np.minimum(fwd[i - 1], fwd[i], out=fwd[i])
            fwd += idx
            rev = out + idx
            for i in range(n - 2, -1, -1):
                np.minimum(rev[i + 1], rev[i], out=rev[i])
        else:
            fwd = np.minimum.accumulate(out - idx, axis=axis)
            fwd += idx
            rev = np.flip(np.minimum.accumulate(np.flip(out + idx, axis), axis=axis), axis)
        rev -= idx
        out = np.minimum(out, np.minimum(fwd, rev, out=fwd))
    return out


_SUBLATTICES = ((1, 1), (0, 0), (1, 0), (0, 1))  # nodes, corners, vertical / horizontal edges


def _lattice_transform(land: np.ndarray) -> np.ndarray:
    """OpenCV's exact transform (float32, half pixels) on the (2H+1, 2W+1) half-pixel
    lattice, to the lattice points in land squares.

    Lattice point (I, J) is I/2 px down and J/2 px right of the NW corner; the nearest point
    of a union of pixel squares from a lattice point is itself a lattice point in a land
    square. Its four sub-lattices (:data:`_SUBLATTICES`, the offsets of ``d2[a::2, b::2]``):
    nodes (pixel centres, H x W), corners ((H+1) x (W+1)), points on the vertical pixel
    edges (H x (W+1), between horizontal neighbours) and on the horizontal ones ((H+1) x W,
    between vertical neighbours)."""
    H, W = land.shape
    on_land = np.zeros((2 * H + 1, 2 * W + 1), np.uint8)
    on_land[1::2, 1::2] = land
    on_land = cv2.dilate(on_land, np.ones((3, 3), np.uint8))
    np.subtract(1, on_land, out=on_land)
    return cv2.distanceTransform(on_land, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def clearance_nodes_px(free: np.ndarray) -> np.ndarray:
    """:func:`clearance_field` in pixels (see there); needs both land and water."""
    free = np.asarray(free, dtype=bool)
    land = ~free
    H, W = free.shape
    s2 = np.sqrt(2.0)
    # the half-pixel lattice's exact transform (the largest, 4 H W points) in a thread
    # (OpenCV and NumPy release the GIL) while the convex corners are worked out here; then
    # its four sub-lattices are recovered in float64, two there and two here
    with ThreadPoolExecutor(1, thread_name_prefix="clearance") as pool:
        lattice = pool.submit(_lattice_transform, land)
        # nodes: the exact distance in water; on land minus the distance to the nearest water
        # centre less half a pixel
        v = 0.5 - _distance_px(land)
        # convex corners of the land: pixel corners with exactly one land pixel among the four
        # around them; the nearest one other than the corner itself
        lp = np.pad(land, 1)
        wp = np.pad(free, 1)
        n_land = (lp[:-1, :-1].astype(np.int8) + lp[:-1, 1:] + lp[1:, :-1] + lp[1:, 1:])
        n_water = (wp[:-1, :-1].astype(np.int8) + wp[:-1, 1:] + wp[1:, :-1] + wp[1:, 1:])
        convex = (n_land == 1) & (n_water >= 1)
        # a corner on the chart's edge is the nearest land of no point on the chart: the cone
        # region beyond it lies outside
        convex[[0, -1], :] = False
        convex[:, [0, -1]] = False
        any_convex = bool(convex.any())
        if not any_convex:
            s_far = np.zeros((H + 1, W + 1))
        else:
            r_other, sq_other = _distance_px(~convex, squares=True)
            cp = np.pad(convex, 1)
            ring1 = cp[:-2, 1:-1] | cp[2:, 1:-1] | cp[1:-1, :-2] | cp[1:-1, 2:]
            ring2 = cp[:-2, :-2] | cp[:-2, 2:] | cp[2:, :-2] | cp[2:, 2:]
            r_other[convex] = np.where(ring1[convex], 1.0, np.where(ring2[convex], s2, 2.0))
            sq_other[convex] = np.where(ring1[convex], 1, np.where(ring2[convex], 2, 4))
            s_far = _cone_bound_px(r_other, sq_other)
            del sq_other
        d2 = lattice.result()
        del lattice  # the future holds the transform (64 MB at 2000 px) as long as it lives
        (a0, b0), (a1, b1), (a2, b2), (a3, b3) = _SUBLATTICES
        first = pool.submit(lambda d: (_exact_float64(d[a0::2, b0::2], 0.5),
                                       _exact_float64(d[a1::2, b1::2], 0.5)), d2)
        dv = _exact_float64(d2[a2::2, b2::2], 0.5)
        dh = _exact_float64(d2[a3::2, b3::2], 0.5)
        dn, dc = first.result()
        del first, d2
    np.copyto(v, dn, where=free)
    if any_convex:
        # a corner farther than d(z0) + sqrt 2 is no point's nearest land in the quarter
        s_far[r_other > dc + s2 + 1e-3] = 0.0
    # slack at every lattice point: the largest over-read bound of the water quarters around
    # it (a quarter of pixel P at its corner z0 has the bound s_far(z0) at its four
    # vertices; where z0 is a convex corner and the land pixel lies across z0 from P, also
    # CONE_APEX_PX at its three other vertices)
    sc = np.where(n_water > 0, s_far, 0.0)
    m = np.maximum(s_far[:-1], s_far[1:])  # (H, W+1): the two ends of a vertical edge
    sn = np.maximum(m[:, :-1], m[:, 1:])
    sn[land] = 0.0
    water_beside = np.zeros((H, W + 1), bool)
    water_beside[:, :-1] |= free
    water_beside[:, 1:] |= free
    m[~water_beside] = 0.0
    sv = m
    m = np.maximum(s_far[:, :-1], s_far[:, 1:])  # (H+1, W): of a horizontal edge
    water_beside = np.zeros((H + 1, W), bool)
    water_beside[:-1] |= free
    water_beside[1:] |= free
    m[~water_beside] = 0.0
    sh = m
    del m, water_beside, s_far
    ci, cj = np.nonzero(convex)
    for dr in (0, 1):
        for dcol in (0, 1):
            r, c = ci - dr, cj - dcol  # pixel (r, c) has the convex corner at (dr, dcol)
            ok = (r >= 0) & (r < H) & (c >= 0) & (c < W)
            r, c = r[ok], c[ok]
            ra, ca = r + 2 * dr - 1, c + 2 * dcol - 1  # the pixel across the corner
            inside = (ra >= 0) & (ra < H) & (ca >= 0) & (ca < W)
            keep = np.zeros(r.shape, bool)
            keep[inside] = land[ra[inside], ca[inside]]
            keep &= free[r, c]
            r, c = r[keep], c[keep]
            if r.size:
                sn[r, c] = np.maximum(sn[r, c], CONE_APEX_PX)
                sv[r, c + dcol] = np.maximum(sv[r, c + dcol], CONE_APEX_PX)
                sh[r + dr, c] = np.maximum(sh[r + dr, c], CONE_APEX_PX)
    dn -= sn  # now the interpolant's ceilings at the lattice points
    dc -= sc
    dv -= sv
    dh -= sh
    tn, tc, tv, th = dn, dc, dv, dh
    del sn, sc, sv, sh
    # the half-pixel band outside the outermost centres holds the edge value: a lattice point
    # on the chart's edge bounds the interpolant at its projection (top/bottom, then sides)
    for i in (0, -1):
        np.minimum(tn[i], th[i], out=tn[i])
        np.minimum(tv[i], tc[i], out=tv[i])
    for j in (0, -1):
        np.minimum(tn[:, j], tv[:, j], out=tn[:, j])
        np.minimum(th[:, j], tc[:, j], out=th[:, j])
    # lower every node by the largest excess of the bounds it takes part in (itself, the
    # edge points and corners between it and its neighbours): each mean then drops by at
    # least its own excess
    drop = np.maximum(v - tn, 0.0)
    x = 0.5 * (v[:, :-1] + v[:, 1:]) - tv[:, 1:W]
    np.maximum(drop[:, :-1], x, out=drop[:, :-1])
    np.maximum(drop[:, 1:], x, out=drop[:, 1:])
    x = 0.5 * (v[:-1] + v[1:]) - th[1:H]
    np.maximum(drop[:-1], x, out=drop[:-1])
    np.maximum(drop[1:], x, out=drop[1:])
    x = 0.25 * (v[:-1, :-1] + v[:-1, 1:] + v[1:, :-1] + v[1:, 1:]) - tc[1:H, 1:W]
    for view in (drop[:-1, :-1], drop[:-1, 1:], drop[1:, :-1], drop[1:, 1:]):
        np.maximum(view, x, out=view)
    v -= drop
    # axis neighbours at most 1 px apart (lowering keeps every bound above)
    return _l1_envelope(v)


def clearance_field(free: np.ndarray, meters_per_pixel: float) -> np.ndarray:
    """Signed clearance in metres at every cell centre: positive in water, negative on land.

    Contract, everywhere on the chart (x in [0, H res], y in [0, W res]) where the bilinear
    interpolant of these values with cell centres as nodes is evaluated
    (:meth:`OccupancyGrid.clearance_at`, ``clearance_north_up`` in the kernels and CasADi,
    the edge value held in the half-pixel band outside the outermost centres):

    * **a lower bound**: the interpolant never exceeds the exact Euclidean distance from the
      point to the union of the land pixels taken as closed squares (on land that distance
      is 0, so the interpolant is <= 0 there: no land point reads as water);
    * **Lipschitz**: axis-neighbour values differ by at most ``res``, so the interpolant has
      |d/dx|, |d/dy| <= 1 (|grad| <= sqrt 2) everywhere;
    * **close**: in water a node is at most 0.5 px below its exact distance (it is lowered
      only where the bound needs it: by 0.30-0.38 px at a node next to a convex land corner,
      by the same along the straight run of nodes behind it, a few hundredths of a pixel
      near other corners, not at all beside straight shores); between nodes the interpolant
      of even the exact values can read up to 0.5 px low in a channel 2 px wide (0.71 px
      between four diagonal islets), so no bilinear lower bound is closer there. On land the
      nodes hold minus the distance from the centre to the nearest water centre, less half
      a pixel (only ever lowered).

    How: the exact distance to the land squares is computed on the half-pixel lattice
    (centres, edge midpoints, pixel corners; one exact EDT). On each half-pixel square
    between lattice points (a quarter of an interpolation cell) the interpolant of the
    nodes is bilinear, and so is the interpolant of the lattice values; the latter
    over-reads the exact distance only through the cone of a convex land corner, by at most
    the bounds above (CONE_APEX_PX, CONE_NEAR_PX, cone_far_px). So it is enough that at
    every lattice point the nodes' interpolant is below the exact distance less the bound
    of the quarters around it: the nodes are lowered to satisfy that, then to the
    Lipschitz envelope. An all-water chart holds :data:`FAR_M` everywhere (an all-land one
    ``-FAR_M``), finite so that interpolation and the kernels never meet inf.
    """
    free = np.asarray(free, dtype=bool)
    res = float(meters_per_pixel)
    if free.all():
        return np.full(free.shape, FAR_M)
    if not free.any():
        return np.full(free.shape, -FAR_M)
    return clearance_nodes_px(free) * res


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """Where the vehicle may go.

    Attributes:
        free: (H, W) bool, True where the vehicle may go (water). Row 0 is the north edge.
        meters_per_pixel: cell size in metres (> 0).
        georef: optional lat/lon georeference of the chart.
        clearance_m: (H, W) signed distance to land in metres (see :func:`clearance_field`).
    """

    free: np.ndarray
    meters_per_pixel: float = 10.0
    georef: Georef | None = None
    clearance_m: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self):
        free = np.ascontiguousarray(np.asarray(self.free, dtype=bool))
        if free.ndim != 2 or min(free.shape) < 1:
            raise ValueError(f"free mask must be a non-empty 2-D array, got shape {free.shape}")
        if not (np.isfinite(self.meters_per_pixel) and self.meters_per_pixel > 0):
            raise ValueError(f"meters_per_pixel must be > 0, got {self.meters_per_pixel}")
        free.setflags(write=False)
        object.__setattr__(self, "free", free)
        object.__setattr__(self, "meters_per_pixel", float(self.meters_per_pixel))
        if self.clearance_m is None:
            clr = clearance_field(free, self.meters_per_pixel)
        else:
            clr = np.asarray(self.clearance_m, dtype=float)
            if clr.shape != free.shape:
                raise ValueError(f"clearance_m shape {clr.shape} != free shape {free.shape}")
        clr = np.ascontiguousarray(clr)
        clr.setflags(write=False)
        object.__setattr__(self, "clearance_m", clr)

    # --- shape and extent -------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape  # type: ignore[return-value]

    @property
    def extent_m(self) -> tuple[float, float]:
        """(x_max, y_max): the chart covers x in [0, x_max] (north), y in [0, y_max] (east)."""
        H, W = self.shape
        return H * self.meters_per_pixel, W * self.meters_per_pixel

    @property
    def water_fraction(self) -> float:
        return float(self.free.mean())

    # --- frame conversions ------------------------------------------------------------
    def rc_to_xy(self, rc) -> np.ndarray:
        """Cell (row, col) indices, shape (..., 2), to the NED (x, y) of their centres."""
        rc = np.asarray(rc, dtype=float)
        H = self.shape[0]
        res = self.meters_per_pixel
        return np.stack([(H - rc[..., 0] - 0.5) * res, (rc[..., 1] + 0.5) * res], axis=-1)

    def xy_to_rc(self, xy) -> np.ndarray:
        """NED (x, y), shape (..., 2), to the integer (row, col) of the cell holding it.

        Points outside the chart give indices outside [0, H) x [0, W); see :meth:`contains`.
        """
        return cell_index(xy, self.shape[0], self.meters_per_pixel)

    def contains(self, xy) -> np.ndarray:
        """True where (x, y) lies on the chart (closed extent)."""
        xy = np.asarray(xy, dtype=float)
        xm, ym = self.extent_m
        return (xy[..., 0] >= 0) & (xy[..., 0] <= xm) & (xy[..., 1] >= 0) & (xy[..., 1] <= ym)

    def is_free(self, xy) -> np.ndarray:
        """True where (x, y) is on the chart and in a water cell (nearest-cell lookup)."""
        xy = np.asarray(xy, dtype=float)
        rc = self.xy_to_rc(xy)
        H, W = self.shape
        r = np.clip(rc[..., 0], 0, H - 1)
        c = np.clip(rc[..., 1], 0, W - 1)
        return self.contains(xy) & self.free[r, c]

    def clearance_at(self, xy) -> np.ndarray:
        """Bilinear interpolation of :attr:`clearance_m` at (x, y), shape (..., 2) -> (...).

        Cell centres are the nodes; outside the outermost centres the edge value is held
        (clamped).
        """
        return cell_centre_bilinear(self.clearance_north_up, self.meters_per_pixel, xy)

    @property
    def clearance_north_up(self) -> np.ndarray:
        """:attr:`clearance_m` with row index i ascending north: value at x_i = (i + 0.5) res."""
        return self.clearance_m[::-1]

    # --- georeference -----------------------------------------------------------------
    def xy_to_latlon(self, xy) -> np.ndarray:
        """NED (x, y) -> (lat, lon) in degrees. Needs a georeferenced chart."""
        if self.georef is None:
            raise ValueError("chart is not georeferenced (no world file or GeoTIFF tags)")
        return self.georef.xy_to_latlon(xy)

    def latlon_to_xy(self, latlon) -> np.ndarray:
        """(lat, lon) in degrees -> NED (x, y). Needs a georeferenced chart."""
        if self.georef is None:
            raise ValueError("chart is not georeferenced (no world file or GeoTIFF tags)")
        return self.georef.latlon_to_xy(latlon)


def cell_index(xy, n_rows: int, res: float) -> np.ndarray:
    """NED (x, y), shape (..., 2), to the integer (row, col) of the cell holding it on a
    chart of ``n_rows`` rows of ``res`` m (rows north to south); outside the chart the
    indices fall outside it. ``OccupancyGrid.xy_to_rc`` and the seafloor's per-cell
    tables use this."""
    xy = np.asarray(xy, dtype=float)
    r = np.floor(n_rows - xy[..., 0] / res).astype(np.int64)
    c = np.floor(xy[..., 1] / res).astype(np.int64)
    return np.stack([r, c], axis=-1)

def cell_centre_bilinear(f_north_up: np.ndarray, res: float, xy) -> np.ndarray:
    """Bilinear interpolation at (x, y), shape (..., 2) -> (...), of a per-cell table
    ``f_north_up`` (H, W) whose row i ascends north: node (i, j) at the cell centre
    x = (i + 0.5) res, y = (j + 0.5) res (NED metres). Outside the outermost centres the
    edge value is held (clamped). The one lookup behind ``OccupancyGrid.clearance_at``,
    the seafloor's ``DepthLimitField.at`` and the reference planner's segment checks. A
    C-contiguous table is read by flat gathers (``take``: several times faster than 2-D
    fancy indexing, the same values); a caller that looks up often keeps one."""
    xy = np.asarray(xy, dtype=float)
    H, W = f_north_up.shape
    # continuous index along x (north, ascending) and y (east)
    fi = np.clip(xy[..., 0] / res - 0.5, 0.0, H - 1.0)
    fj = np.clip(xy[..., 1] / res - 0.5, 0.0, W - 1.0)
    i0 = np.minimum(np.floor(fi).astype(np.int64), max(H - 2, 0))
    j0 = np.minimum(np.floor(fj).astype(np.int64), max(W - 2, 0))
    i1 = np.minimum(i0 + 1, H - 1)
    j1 = np.minimum(j0 + 1, W - 1)
    ti, tj = fi - i0, fj - j0
    if f_north_up.flags.c_contiguous:
        flat = f_north_up.reshape(-1)
        i0 *= W
        i1 *= W

        def f(i, j):
            return flat.take(i + j)
    else:
        def f(i, j):
            return f_north_up[i, j]
    return ((1 - ti) * (1 - tj) * f(i0, j0) + (1 - ti) * tj * f(i0, j1)
            + ti * (1 - tj) * f(i1, j0) + ti * tj * f(i1, j1))
