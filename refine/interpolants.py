"""The engine's sampled fields as CasADi functions (docs/model.md).

Every field the refinement needs -- the current, the land clearance and the obstacle tracks
-- is a table on a regular grid that the NumPy evaluator interpolates linearly and clamps
at the edge. Here each one becomes a ``casadi.interpolant(..., "linear", ...)`` called on a
clamped argument, so that the program and the evaluator agree on every value.

CasADi's interpolant reads its values in Fortran (column-major) order: for nodes
``[x_nodes, y_nodes]`` the value at (x_i, y_j) must sit at index ``i + nx * j``, which is
``values.ravel(order="F")`` of an (nx, ny) array. C order transposes the table silently
(tests/test_refine.py checks the interpolants against ``CurrentField.sample`` and
``OccupancyGrid.clearance_at``). Outside its nodes CasADi extrapolates linearly; the engine
clamps, so the argument is clamped (``fmin``/``fmax``) before the lookup.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np


def _nodes(first: float, step: float, n: int) -> np.ndarray:
    """Node coordinates ``first + step * arange(n)``; a single node is doubled (CasADi
    needs two per axis), which with duplicated values is the same constant field."""
    return first + step * np.arange(max(int(n), 2), dtype=float)


def _pad_axis(values: np.ndarray, axis: int) -> np.ndarray:
    """Repeat a length-1 axis to length 2 (see :func:`_nodes`)."""
    if values.shape[axis] == 1:
        values = np.repeat(values, 2, axis=axis)
    return values


def _values(table: np.ndarray) -> list:
    """A table's values for ``casadi.interpolant``, in Fortran order, as a Python list:
    the same numbers, but CasADi's wrapper takes a list of a 2000 px chart's 4 M values
    in ~0.25 s and the NumPy array in ~0.35-0.6 s."""
    return np.asarray(table, dtype=float).ravel(order="F").tolist()


def grid_interpolant(name: str, x0: float, dx: float, y0: float, dy: float,
                     values: np.ndarray) -> ca.Function:
    """Bilinear, clamped interpolation of an (nx, ny) table; ``[i, j]`` at (x0 + i dx, y0 + j dy).

    Returns a CasADi Function ``f(xy (2,)) -> scalar`` that evaluates, with SX or MX or
    numbers, exactly what ``CurrentField.sample`` / ``OccupancyGrid.clearance_at`` compute.
    """
    values = np.asarray(values, dtype=float)
    if values.ndim != 2:
        raise ValueError(f"{name}: values must be a 2-D (nx, ny) table, got {values.shape}")
    nx, ny = values.shape
    table = _pad_axis(_pad_axis(values, 0), 1)
    xs = _nodes(x0, dx, nx)
    ys = _nodes(y0, dy, ny)
    lut = ca.interpolant(name + "_lut", "linear", [xs.tolist(), ys.tolist()],
                         _values(table))
    xy = ca.SX.sym("xy", 2)
    xc = ca.fmin(ca.fmax(xy[0], xs[0]), x0 + dx * (nx - 1))
    yc = ca.fmin(ca.fmax(xy[1], ys[0]), y0 + dy * (ny - 1))
    return ca.Function(name, [xy], [lut(ca.vertcat(xc, yc))], ["xy"], [name])


def _axis_nodes(a: np.ndarray) -> np.ndarray:
    """An uneven axis's nodes for CasADi; a single node gets a second one 1 further on
    (with duplicated values: the same constant)."""
    a = np.asarray(a, dtype=float).reshape(-1)
    return a if a.size > 1 else np.array([a[0], a[0] + 1.0])


def table_interpolant(name: str, field, values: np.ndarray) -> ca.Function:
    """``f(xy (2,), z, t) -> scalar``: a forecast table ``values`` (nt, nz, nx, ny) on
    ``field``'s nodes, times and depths (``CurrentField.table``) interpolated as
    ``CurrentField.sample`` does: linear in each of x, y, z, t (the 16-corner product
    rule; CasADi's n-D "linear" interpolant is exactly that), every argument clamped to its
    axis. The grid axes are (x, y, z, t), so the values go in as the (nx, ny, nz, nt)
    array raveled in Fortran order (x fastest)."""
    times, depths = field.table[:2]
    nt, nz, nx, ny = values.shape
    arr = np.transpose(np.asarray(values, dtype=float), (2, 3, 1, 0))  # (nx, ny, nz, nt)
    for ax in range(4):
        arr = _pad_axis(arr, ax)
    xs = _nodes(field.x0, field.dx, nx)
    ys = _nodes(field.y0, field.dy, ny)
    zs, ts = _axis_nodes(depths), _axis_nodes(times)
    lut = ca.interpolant(name + "_lut", "linear", [a.tolist() for a in (xs, ys, zs, ts)],
                         _values(arr))
    xy = ca.SX.sym("xy", 2)
    z = ca.SX.sym("z")
    t = ca.SX.sym("t")

    def clamp(v, lo, hi):
        return ca.fmin(ca.fmax(v, lo), hi)

    arg = ca.vertcat(clamp(xy[0], xs[0], field.x0 + field.dx * (nx - 1)),
                     clamp(xy[1], ys[0], field.y0 + field.dy * (ny - 1)),
                     clamp(z, depths[0], depths[-1]), clamp(t, times[0], times[-1]))
    return ca.Function(name, [xy, z, t], [lut(arg)], ["xy", "z", "t"], [name])


_CACHE: list = []
_CACHE_SIZE = 4


def _shared(kind: str, obj, make) -> ca.Function:
    """The function ``make()`` for field ``obj``, built once while ``obj`` is among the
    last few fields asked for (it is held here, so its id cannot be reused). A 2000 px
    chart's clearance table takes ~1 s to become an interpolant and its current ~1.5 s
    (4 M values each, load ~2): the refinement's programs (the whole path's, a window's
    with and without obstacle rows) and its gain model share them."""
    for k, o, f in _CACHE:
        if k == kind and o is obj:
            return f
    f = make()
    _CACHE.append((kind, obj, f))
    del _CACHE[:-_CACHE_SIZE]
    return f


def current_function(field) -> ca.Function:
    """``c(xy (2,), z, t) -> (u_north, v_east) (2,)`` (m/s) from an
    ``engine.current.CurrentField``: its ``sample(xy, z, t)`` as a CasADi function, the
    refinement's one current lookup. A steady, depth-uniform field is bilinear in xy (z
    and t do not enter the value); a forecast table (``field.varying``) is linear in x, y,
    z and t (:func:`table_interpolant`); drifting Lamb vortices are analytic, where they
    are at t. Built once per field (:func:`_shared`)."""
    return _shared("current", field, lambda: _current_function(field))


def _current_function(field) -> ca.Function:
    drift = getattr(field, "drifting", None)
    if drift is not None:  # drifting Lamb vortices (issue 12): analytic, where they are at t
        base = _current_function(replace(field, drifting=None))
        xy = ca.SX.sym("xy", 2)
        z = ca.SX.sym("z")
        t = ca.SX.sym("t")
        c = base(xy, z, t)
        for x0, y0, g, d, vn, ve in np.asarray(drift, float):
            dx = xy[0] - (x0 + vn * t)
            dy = xy[1] - (y0 + ve * t)
            q = (dx * dx + dy * dy) / (d * d)
            factor = ca.if_else(q < 1e-8, 1.0 - 0.5 * q,
                                (1.0 - ca.exp(-q)) / ca.fmax(q, 1e-8))
            k = g / (2.0 * np.pi * d * d) * factor
            c = c + ca.vertcat(k * dy, -k * dx)
        return ca.Function("current", [xy, z, t], [c], ["xy", "z", "t"], ["c"])
    if getattr(field, "table_varying", getattr(field, "varying", False)):
        _, _, ut, vt = field.table
        fu = table_interpolant("u_north", field, ut)
        fv = table_interpolant("v_east", field, vt)
        xy = ca.SX.sym("xy", 2)
        z = ca.SX.sym("z")
        t = ca.SX.sym("t")
        return ca.Function("current", [xy, z, t], [ca.vertcat(fu(xy, z, t), fv(xy, z, t))],
                           ["xy", "z", "t"], ["c"])
    fu = grid_interpolant("u_north", field.x0, field.dx, field.y0, field.dy, field.u_north)
    fv = grid_interpolant("v_east", field.x0, field.dx, field.y0, field.dy, field.v_east)
    xy = ca.SX.sym("xy", 2)
    z = ca.SX.sym("z")
    t = ca.SX.sym("t")
    return ca.Function("current", [xy, z, t], [ca.vertcat(fu(xy), fv(xy))],
                       ["xy", "z", "t"], ["c"])


def clearance_function(grid) -> ca.Function:
    """``clearance(xy (2,)) -> m`` from a ``maps.grid.OccupancyGrid``: its cell centres as
    nodes (``engine.frame.cell_centre_axes``), rows ascending north
    (``clearance_north_up``). Built once per grid (:func:`_shared`)."""
    return _shared("clearance", grid, lambda: _clearance_function(grid))


def _clearance_function(grid) -> ca.Function:
    from engine.frame import cell_centre_axes

    a = cell_centre_axes(grid)
    return grid_interpolant("clearance", a.x0, a.dx, a.y0, a.dy,
                            np.asarray(grid.clearance_north_up))


def obstacle_functions(tracks):
    """Obstacle centre and radius as functions of (obstacle index j, time t).

    ``tracks`` is an ``engine.obstacles.ObstacleTracks`` (``dt_s``, ``center``
    (n_obs, n_t, 2), ``radius`` (n_obs, n_t)). Returns ``f(j, t) -> (x_o, y_o, R)`` (3,),
    linear in t between table times and held after the last (before 0 too); ``j`` must be an
    integer value (a node of the table), so no blending between obstacles happens. None when
    there are no obstacles.
    """
    center = np.asarray(tracks.center, dtype=float)
    radius = np.asarray(tracks.radius, dtype=float)
    n_obs = center.shape[0] if center.ndim == 3 else 0
    if n_obs == 0:
        return None
    n_t = center.shape[1]
    dt = float(tracks.dt_s) if n_t > 1 else 1.0
    parts = [center[..., 0], center[..., 1], radius]
    funcs = [grid_interpolant(nm, 0.0, 1.0, 0.0, dt, v)
             for nm, v in zip(("obs_x", "obs_y", "obs_r"), parts)]
    j = ca.SX.sym("j")
    t = ca.SX.sym("t")
    arg = ca.vertcat(j, t)
    return ca.Function("obstacle", [j, t], [ca.vertcat(*[f(arg) for f in funcs])],
                       ["j", "t"], ["xyr"])
