"""The seafloor as the planner enforces it: the deepest allowed depth at every point.

A bathymetry file (``ocean.read_bathymetry``) gives the seafloor depth at each chart
cell's centre and corners. From it :func:`seafloor_limits` makes

* the per-cell limit ``min(depth_max, seafloor - bottom_clearance)``, the seafloor taken
  as the shallowest point of the file's bilinear surface over the cell: its corners, where
  its edges cross the file's grid lines and the file's nodes inside it
  (:func:`surface_cell_min`, :func:`cell_seafloor`);
* a 3 x 3 minimum filter of that (:class:`DepthLimitField`'s nodes): the limit is then
  interpolated bilinearly between cell centres, like the clearance, and a point's
  bilinear stencil (the four centres around it) lies within the 3 x 3 neighbourhood of
  the cell holding the point, so the interpolated limit is never deeper than that cell's
  own limit anywhere in the cell -- a lower bound, the safe side, and smooth enough for
  the refinement's interpolant;
* the cells where no depth is allowed (the seafloor shallower than ``bottom_clearance +
  depth_min``): the grid makes them land (:func:`grid_with_shallows_as_land`), so the
  clearance field, the reference planner and everything downstream avoid them.

Every backend reads the same nodes: the evaluator (:meth:`DepthLimitField.at`, the
specification), the Taichi kernel (the nodes appended to its clearance table) and the
refinement (a CasADi interpolant of the nodes). Without a bathymetry file the world has
no :class:`DepthLimitField` and the vehicle's ``depth_max`` is the limit, as before.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class DepthLimitField:
    """The deepest allowed depth, bilinear between the chart's cell centres.

    Attributes:
        limit_north_up: (H, W) the nodes (m, positive down), row i ascending north (node
            (i, j) at x = (i + 0.5) res, y = (j + 0.5) res: ``grid.clearance_north_up``'s
            layout); already <= the vehicle's depth_max and 3 x 3 min-filtered.
        meters_per_pixel: the chart's cell size.
        cell_limit_m: (H, W) the unfiltered per-cell limit, rows north to south (as
            ``grid.free``): min(depth_max, shallowest seafloor of the cell - clearance).
        seafloor_m: (H, W) the shallowest seafloor depth of each cell (of the file's
            surface over it), rows north to south.
        bottom_clearance_m: the clearance kept above the seafloor.
        source: what path.json records about the file (a dict).
    """

    limit_north_up: np.ndarray
    meters_per_pixel: float
    cell_limit_m: np.ndarray
    seafloor_m: np.ndarray
    bottom_clearance_m: float
    source: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("limit_north_up", "cell_limit_m", "seafloor_m"):
            a = np.ascontiguousarray(np.asarray(getattr(self, name), dtype=np.float64))
            if a.ndim != 2 or not np.isfinite(a).all():
                raise ValueError(f"{name} must be a finite 2-D array")
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def shape(self) -> tuple[int, int]:
        return self.limit_north_up.shape  # type: ignore[return-value]

    @property
    def shallowest_m(self) -> float:
        """The smallest node value: no interpolated limit is shallower (the kernel's
        convex-hull shortcut uses it)."""
        return float(self.limit_north_up.min())

    def at(self, xy) -> np.ndarray:
        """The deepest allowed depth at (x, y), shape (..., 2) -> (...): bilinear between
        the cell centres, the edge value held outside (``OccupancyGrid.clearance_at``'s
        rule, to the same arithmetic)."""
        from maps.grid import cell_centre_bilinear

        return cell_centre_bilinear(self.limit_north_up, self.meters_per_pixel, xy)

    def cell_rc(self, xy) -> np.ndarray:
        """(..., 2) integer (row, col) of the cell holding (x, y), clamped to the chart
        (rows north to south, as ``cell_limit_m`` and ``seafloor_m``)."""
        from maps.grid import cell_index

        H, W = self.cell_limit_m.shape
        rc = cell_index(xy, H, self.meters_per_pixel)
        return np.stack([np.clip(rc[..., 0], 0, H - 1), np.clip(rc[..., 1], 0, W - 1)],
                        axis=-1)

    def cell_limit_at(self, xy) -> np.ndarray:
        """The unfiltered limit of the cell holding (x, y) (clamped to the chart)."""
        rc = self.cell_rc(xy)
        return self.cell_limit_m[rc[..., 0], rc[..., 1]]


def cell_seafloor(centre_m, corner_m=None, node_rc=None, node_m=None) -> np.ndarray:
    """The shallowest seafloor of each cell: min of its centre (H, W), its four corners
    ((H + 1, W + 1), rows north to south) and the file's nodes that fall inside it
    (``node_rc`` (n, 2) integer cell indices, ``node_m`` (n,) their depths; nodes off the
    chart are ignored). The file's surface is bilinear between its nodes, so over a cell
    it is lowest at a corner, at a node inside, or where one of the file's grid lines
    crosses the cell's edge; that last point is the one not sampled (it lies at most
    (cell size) x (the change of slope across the line) below the sampled values)."""
    s = np.asarray(centre_m, dtype=float)
    out = s.copy()
    if corner_m is not None:
        c = np.asarray(corner_m, dtype=float)
        if c.shape != (s.shape[0] + 1, s.shape[1] + 1):
            raise ValueError(f"corner depths must be (H + 1, W + 1) = "
                             f"{(s.shape[0] + 1, s.shape[1] + 1)}, got {c.shape}")
        out = np.minimum.reduce([out, c[:-1, :-1], c[:-1, 1:], c[1:, :-1], c[1:, 1:]])
    if node_rc is not None and len(node_rc):
        rc = np.asarray(node_rc, dtype=np.int64).reshape(-1, 2)
        v = np.asarray(node_m, dtype=float).reshape(-1)
        H, W = s.shape
        on = (rc[:, 0] >= 0) & (rc[:, 0] < H) & (rc[:, 1] >= 0) & (rc[:, 1] < W)
        np.minimum.at(out, (rc[on, 0], rc[on, 1]), v[on])
    return out


def _bilinear(v: np.ndarray, fi, fj) -> np.ndarray:
    """Bilinear value of the node table ``v`` (n1, n2) at fractional indices (fi, fj),
    clamped to the table: the reader's arithmetic (``ocean.regrid.node_bilinear``)."""
    from ocean.regrid import node_bilinear

    return node_bilinear(v, fi, fj)


def _edge_min(v, a0, b0, a1, b1, e0, e1) -> np.ndarray:
    """The lowest value of the file's surface along each chart-cell edge (a0, b0) ->
    (a1, b1) (fractional node indices; e0, e1 the values at its ends): the ends and
    where it crosses the file's grid lines (the bilinear surface's kinks along the edge),
    the crossings evaluated only on the edges that have one."""
    out = np.minimum(e0, e1)
    flat = out.reshape(-1)
    a0, b0, a1, b1 = (np.asarray(q, float).reshape(-1) for q in (a0, b0, a1, b1))
    for p0, p1 in ((a0, a1), (b0, b1)):
        lo, hi = np.minimum(p0, p1), np.maximum(p0, p1)
        base = np.floor(lo)
        n = (np.floor(hi) - base).astype(np.int64)
        for m in range(int(n.max(initial=0))):
            k = base + 1 + m
            idx = np.flatnonzero((m < n) & (k > lo))
            if not idx.size:
                continue
            t = np.clip((k[idx] - p0[idx]) / (p1[idx] - p0[idx]), 0.0, 1.0)
            val = _bilinear(v, a0[idx] + t * (a1[idx] - a0[idx]),
                            b0[idx] + t * (b1[idx] - b0[idx]))
            flat[idx] = np.minimum(flat[idx], val)
    return out


def surface_cell_min(values, fi, fj, corner_m=None) -> np.ndarray:
    """(H, W) the lowest value over each chart cell of a file's bilinear surface.

    ``values`` (n1, n2): the file's nodes; ``fi``, ``fj`` (H + 1, W + 1): the fractional
    node indices of the chart cells' corners (rows north to south); ``corner_m`` the
    surface's values there if already known. A bilinear surface over a cell is lowest on
    the cell's boundary, at a corner or where an edge crosses one of the file's grid
    lines (its kinks), or at a file node inside the cell (add those with
    :func:`cell_seafloor`): the corners and crossings are taken here. Exact for edges along
    the file's axes; a chart rotated against the file (meridian convergence) leaves the
    curvature of the bilinear term along an edge, of the order of the twist times the
    rotation: negligible over one chart cell.
    """
    v = np.asarray(values, dtype=float)
    fi, fj = np.asarray(fi, float), np.asarray(fj, float)
    c = _bilinear(v, fi, fj) if corner_m is None else np.asarray(corner_m, float)
    horiz = _edge_min(v, fi[:, :-1], fj[:, :-1], fi[:, 1:], fj[:, 1:],
                      c[:, :-1], c[:, 1:])  # (H + 1, W)
    vert = _edge_min(v, fi[:-1], fj[:-1], fi[1:], fj[1:], c[:-1], c[1:])  # (H, W + 1)
    return np.minimum.reduce([horiz[:-1], horiz[1:], vert[:, :-1], vert[:, 1:]])


def min_filter3(a: np.ndarray) -> np.ndarray:
    """3 x 3 minimum filter, the edge held (``scipy.ndimage.minimum_filter``, nearest)."""
    from scipy import ndimage

    return ndimage.minimum_filter(np.asarray(a, dtype=float), size=3, mode="nearest")


def seafloor_limits(seafloor_m, meters_per_pixel: float, depth_min: float, depth_max: float,
                    bottom_clearance: float, source: dict | None = None
                    ) -> tuple[DepthLimitField, np.ndarray]:
    """(the :class:`DepthLimitField`, the (H, W) mask of cells with no allowed depth).

    ``seafloor_m`` (H, W): the shallowest seafloor depth of each cell (rows north to south,
    :func:`cell_seafloor`). A cell is closed where seafloor - bottom_clearance <
    depth_min: no depth within the vehicle's limits keeps the clearance there.
    """
    s = np.asarray(seafloor_m, dtype=float)
    cell = np.minimum(float(depth_max), s - float(bottom_clearance))
    closed = cell < float(depth_min)
    nodes = min_filter3(cell)[::-1]
    return DepthLimitField(limit_north_up=nodes, meters_per_pixel=float(meters_per_pixel),
                           cell_limit_m=cell, seafloor_m=s,
                           bottom_clearance_m=float(bottom_clearance),
                           source=dict(source or {})), closed


def grid_with_shallows_as_land(grid, closed: np.ndarray):
    """``grid`` with the ``closed`` cells made land (its clearance field recomputed); the
    same grid object where no water cell closes."""
    from maps.grid import OccupancyGrid

    closed = np.asarray(closed, dtype=bool)
    if not (closed & grid.free).any():
        return grid
    return OccupancyGrid(grid.free & ~closed, grid.meters_per_pixel, grid.georef)
