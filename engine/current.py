"""The ocean current: Lamb vortices (Garau et al.) and the sampled field everything uses.

Downstream code (the evaluator, the DE fitness kernel, the refinement, the reports) sees
only a :class:`CurrentField`: a horizontal current sampled on a regular grid and
interpolated bilinearly (docs/model.md, "Current"). A field built from vortices, a uniform
one, or a gridded one read from a file are all the same object. A forecast
(``ocean.read_forecast``) adds a time and a depth axis (:meth:`CurrentField.from_table`):
the field is then trilinear in (x, y, t) and linear in depth, clamped at the edges of every
axis; ``u_north``/``v_east`` stay the (nx, ny) layer at the departure (t = 0) and the top
depth, and ``u_table``/``v_table`` hold the whole (nt, nz, nx, ny) forecast.

Frame: NED metres, x north, y east (docs/model.md). Velocities in m/s as (u_north, v_east).

Taichi is imported lazily (inside :func:`lamb_velocity_taichi`), so importing this module
never initialises it; the caller initialises Taichi with ``engine.backend.init_taichi``.
"""


from dataclasses import dataclass, replace

import numpy as np

_SERIES_Q = 1.0e-8
"""Below this q = r^2/d^2 the factor (1 - exp(-q))/q is taken from its series 1 - q/2."""

LAMB_PEAK = 0.6382
"""A Lamb vortex's largest speed is 0.63817 G / (2 pi d) (at r = 1.1209 d): rounded up."""


@dataclass(frozen=True)
class LambVortex:
    """One Lamb vortex.

    Attributes:
        x, y: centre in NED metres (north, east).
        strength: circulation G in m^2/s; G > 0 turns counter-clockwise on the chart
            (north up).
        radius: core radius d in metres (> 0); the speed peaks near r = 1.12 d.
        velocity: (v_north, v_east) m/s: the centre drifts, at (x, y) + velocity t at
            time t (s from departure); (0, 0): still.
    """

    x: float
    y: float
    strength: float
    radius: float
    velocity: tuple = (0.0, 0.0)

    def __post_init__(self):
        for name in ("x", "y", "strength", "radius"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"vortex {name} must be finite, got {value}")
            object.__setattr__(self, name, float(value))
        if self.radius <= 0:
            raise ValueError(f"vortex radius must be > 0 m, got {self.radius}")
        vel = tuple(float(c) for c in self.velocity)
        if len(vel) != 2 or not np.all(np.isfinite(vel)):
            raise ValueError(f"vortex velocity must be two finite numbers, got {self.velocity}")
        object.__setattr__(self, "velocity", vel)

    @property
    def drifts(self) -> bool:
        return self.velocity != (0.0, 0.0)

    def to_dict(self) -> dict:
        out = {"x": self.x, "y": self.y, "strength": self.strength, "radius": self.radius}
        if self.drifts:
            out["velocity"] = list(self.velocity)
        return out


def _vortex_array(vortices) -> np.ndarray:
    """Vortices (LambVortex list or (n, 4) array x, y, G, d) -> float (n, 4) array."""
    if isinstance(vortices, np.ndarray):
        arr = np.asarray(vortices, dtype=float).reshape(-1, 4)
    else:
        arr = np.array([[v.x, v.y, v.strength, v.radius] for v in vortices],
                       dtype=float).reshape(-1, 4)
    return arr


def lamb_velocity(xy, vortices) -> np.ndarray:
    """Summed Lamb-vortex velocity at points ``xy`` (..., 2) -> (..., 2) (u_north, v_east).

    For each vortex (x0, y0, G, d), with r^2 = (x - x0)^2 + (y - y0)^2 and q = r^2/d^2:
    u_north = G (y - y0)/(2 pi d^2) * (1 - exp(-q))/q, v_east = -G (x - x0)/(2 pi d^2) *
    (1 - exp(-q))/q -- the form of docs/model.md with 1/r^2 written as 1/(q d^2), so that
    it is finite (0) at the core; for q < 1e-8 the factor is the series 1 - q/2. The
    Taichi twin evaluates the very same expression.

    The points are taken in blocks of :data:`_LAMB_BLOCK` (the temporaries stay in the
    cache); every point's value is the same operations in the same order as one pass.

    Args:
        xy: points in NED metres, shape (..., 2).
        vortices: sequence of :class:`LambVortex` or an (n, 4) array of x, y, G, d.
    """
    xy = np.asarray(xy, dtype=float)
    vort = _vortex_array(vortices)
    out = np.zeros(xy.shape[:-1] + (2,))
    flat = xy.reshape(-1, 2)
    acc = out.reshape(-1, 2)
    for s in range(0, flat.shape[0], _LAMB_BLOCK):
        e = min(s + _LAMB_BLOCK, flat.shape[0])
        u = np.zeros(e - s)
        v = np.zeros(e - s)
        _lamb_add(flat[s:e, 0], flat[s:e, 1], vort, u, v)
        acc[s:e, 0] = u
        acc[s:e, 1] = v
    return out


_LAMB_BLOCK = 16384
"""Points per block of the NumPy vortex sum (a few 128 KB temporaries)."""


def _lamb_add(px, py, vort, u, v) -> None:
    """Add every vortex's velocity at (px, py) (arrays broadcasting to ``u``'s shape) to
    ``u`` and ``v`` in place, vortex by vortex: the arithmetic of :func:`lamb_velocity`."""
    for x0, y0, g, d in vort:
        dx = px - x0
        dy = py - y0
        q = dx * dx + dy * dy
        q /= d * d
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.exp(-q)
            np.subtract(1.0, f, out=f)
            f /= q  # (1 - exp(-q)) / q; NaN at q = 0, replaced just below
        small = q < _SERIES_Q
        if small.any():
            f[small] = 1.0 - 0.5 * q[small]
        f *= g / (2.0 * np.pi * d * d)
        u += f * dy
        v -= f * dx


def lamb_velocity_axes(xs, ys, vortices) -> tuple[np.ndarray, np.ndarray]:
    """:func:`lamb_velocity` at every node (xs[i], ys[j]) of a tensor grid -> (u_north,
    v_east), each a C-contiguous (len(xs), len(ys)) array: the same numbers, without
    building the (nx, ny, 2) point array, a block of rows at a time."""
    xs = np.asarray(xs, dtype=float).reshape(-1)
    ys = np.asarray(ys, dtype=float).reshape(-1)
    vort = _vortex_array(vortices)
    nx, ny = xs.size, ys.size
    u = np.zeros((nx, ny))
    v = np.zeros((nx, ny))
    rows = max(1, _LAMB_BLOCK // max(ny, 1))
    py = ys[None, :]
    for s in range(0, nx, rows):
        e = min(s + rows, nx)
        _lamb_add(xs[s:e, None], py, vort, u[s:e], v[s:e])
    return u, v


_KERNEL_CACHE: dict = {}


def _lamb_kernel():
    """Build (once) the Taichi kernel of the vortex sum; Taichi must be initialised."""
    if "lamb" in _KERNEL_CACHE:
        return _KERNEL_CACHE["lamb"]
    import taichi as ti

    @ti.kernel
    def lamb_kernel(points: ti.types.ndarray(dtype=ti.f64, ndim=2),
                    vort: ti.types.ndarray(dtype=ti.f64, ndim=2),
                    out: ti.types.ndarray(dtype=ti.f64, ndim=2)):
        for p in range(points.shape[0]):
            u = 0.0
            v = 0.0
            for k in range(vort.shape[0]):
                dx = points[p, 0] - vort[k, 0]
                dy = points[p, 1] - vort[k, 1]
                d2 = vort[k, 3] * vort[k, 3]
                q = (dx * dx + dy * dy) / d2
                factor = 1.0 - 0.5 * q
                if q >= 1.0e-8:
                    factor = (1.0 - ti.exp(-q)) / q
                kk = vort[k, 2] / (2.0 * ti.math.pi * d2) * factor
                u += kk * dy
                v -= kk * dx
            out[p, 0] = u
            out[p, 1] = v

    _KERNEL_CACHE["lamb"] = lamb_kernel
    return lamb_kernel


def lamb_velocity_taichi(xy, vortices) -> np.ndarray:
    """Taichi twin of :func:`lamb_velocity`: same arguments, same numbers (f64).

    Parallel over the points, summing over the vortices in each thread. Needs Taichi
    initialised (``engine.backend.init_taichi``) with ``default_fp=f64``.
    """
    import taichi as ti  # noqa: F401 - lazy: importing this module must not init Taichi

    xy = np.asarray(xy, dtype=float)
    shape = xy.shape[:-1]
    points = np.ascontiguousarray(xy.reshape(-1, 2), dtype=np.float64)
    vort = np.ascontiguousarray(_vortex_array(vortices), dtype=np.float64)
    out = np.zeros((points.shape[0], 2), dtype=np.float64)
    if points.shape[0] == 0 or vort.shape[0] == 0:
        return out.reshape(shape + (2,))
    _lamb_kernel()(points, vort, out)
    return out.reshape(shape + (2,))


def axis_weights(nodes: np.ndarray, q) -> tuple[np.ndarray, np.ndarray]:
    """Lower node index k and weight w of the linear interpolation at ``q`` on ascending
    ``nodes`` (n,): q clamped to [nodes[0], nodes[-1]], k the last node <= q (at most n-2),
    w = (q - nodes[k]) / (nodes[k+1] - nodes[k]); a single node gives k = 0, w = 0."""
    q = np.asarray(q, dtype=float)
    nodes = np.asarray(nodes, dtype=float)
    n = nodes.size
    if n == 1:
        return np.zeros(q.shape, dtype=np.int64), np.zeros(q.shape)
    qc = np.clip(q, nodes[0], nodes[-1])
    k = np.clip(np.searchsorted(nodes, qc, side="right") - 1, 0, n - 2)
    w = (qc - nodes[k]) / (nodes[k + 1] - nodes[k])
    return k, w


@dataclass(frozen=True, eq=False)
class CurrentField:
    """A horizontal current sampled on a regular grid (docs/model.md, "Current").

    Attributes:
        x0, y0: NED position (m) of node (0, 0).
        dx, dy: node spacing (m, > 0) along x (north) and y (east).
        u_north, v_east: (nx, ny) arrays in m/s; [i, j] is the node at
            (x0 + i dx, y0 + j dy), i ascending north.

    Between nodes the field is bilinear; outside the outermost nodes the edge value is
    held (clamped) -- the same index arithmetic as ``OccupancyGrid.clearance_at``.
    """

    x0: float
    y0: float
    dx: float
    dy: float
    u_north: np.ndarray
    v_east: np.ndarray
    times_s: np.ndarray | None = None
    depths_m: np.ndarray | None = None
    u_table: np.ndarray | None = None
    v_table: np.ndarray | None = None
    drifting: np.ndarray | None = None

    def __post_init__(self):
        u = np.ascontiguousarray(np.asarray(self.u_north, dtype=float))
        v = np.ascontiguousarray(np.asarray(self.v_east, dtype=float))
        if u.ndim != 2 or min(u.shape) < 1:
            raise ValueError(f"u_north must be a non-empty (nx, ny) array, got shape {u.shape}")
        if v.shape != u.shape:
            raise ValueError(f"v_east shape {v.shape} != u_north shape {u.shape}")
        if not (np.isfinite(u).all() and np.isfinite(v).all()):
            raise ValueError("current field holds non-finite values")
        for name in ("dx", "dy"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"current node spacing {name} must be > 0 m, got {value}")
            object.__setattr__(self, name, value)
        for name in ("x0", "y0"):
            object.__setattr__(self, name, float(getattr(self, name)))
        u.setflags(write=False)
        v.setflags(write=False)
        object.__setattr__(self, "u_north", u)
        object.__setattr__(self, "v_east", v)
        if self.drifting is not None:
            dr = np.array(np.asarray(self.drifting, dtype=float).reshape(-1, 6))
            if not np.isfinite(dr).all() or (dr[:, 3] <= 0).any():
                raise ValueError("drifting vortices must be finite rows x, y, G, d > 0, "
                                 "v_north, v_east")
            dr.setflags(write=False)
            object.__setattr__(self, "drifting", dr if dr.shape[0] else None)
        if self.u_table is None and self.v_table is None:
            if self.times_s is not None or self.depths_m is not None:
                raise ValueError("times_s/depths_m need u_table and v_table")
            return
        ut = np.ascontiguousarray(np.asarray(self.u_table, dtype=float))
        vt = np.ascontiguousarray(np.asarray(self.v_table, dtype=float))
        ts = np.ascontiguousarray(np.asarray(self.times_s, dtype=float).reshape(-1))
        zs = np.ascontiguousarray(np.asarray(self.depths_m, dtype=float).reshape(-1))
        if ut.ndim != 4 or vt.shape != ut.shape or ut.shape[2:] != u.shape:
            raise ValueError(f"u_table/v_table must be equal (nt, nz, {u.shape[0]}, "
                             f"{u.shape[1]}) arrays, got {ut.shape} and {vt.shape}")
        if ut.shape[:2] != (ts.size, zs.size):
            raise ValueError(f"current table shape {ut.shape} does not match {ts.size} times "
                             f"and {zs.size} depths")
        if not (np.isfinite(ut).all() and np.isfinite(vt).all()
                and np.isfinite(ts).all() and np.isfinite(zs).all()):
            raise ValueError("current table holds non-finite values")
        for name, a in (("times_s", ts), ("depths_m", zs)):
            if a.size > 1 and not np.all(np.diff(a) > 0):
                raise ValueError(f"current {name} must be strictly ascending")
        for name, a in (("u_table", ut), ("v_table", vt), ("times_s", ts), ("depths_m", zs)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @classmethod
    def from_table(cls, x0, y0, dx, dy, u_table, v_table, times_s, depths_m
                   ) -> "CurrentField":
        """A current varying in time and depth: ``u_table``/``v_table`` (nt, nz, nx, ny)
        m/s at ``times_s`` (nt,) seconds from the departure and ``depths_m`` (nz,) metres,
        both ascending (maybe uneven). A table of one time and one depth gives the plain
        steady field."""
        u_table = np.asarray(u_table, dtype=float)
        v_table = np.asarray(v_table, dtype=float)
        times_s = np.asarray(times_s, dtype=float).reshape(-1)
        depths_m = np.asarray(depths_m, dtype=float).reshape(-1)
        if u_table.ndim != 4:
            raise ValueError(f"u_table must be (nt, nz, nx, ny), got shape {u_table.shape}")
        if u_table.shape[:2] == (1, 1):
            return cls(x0, y0, dx, dy, u_table[0, 0], v_table[0, 0])
        tmp = cls(x0, y0, dx, dy, u_table[0, 0], v_table[0, 0], times_s, depths_m,
                  u_table, v_table)
        u0, v0 = tmp.layer(0.0, None)
        return cls(x0, y0, dx, dy, u0, v0, times_s, depths_m, u_table, v_table)

    # --- time and depth -------------------------------------------------------------------
    @property
    def steady(self) -> bool:
        """True when the field does not change in time (no time table, no drifting
        vortex)."""
        return (self.times_s is None or self.times_s.size == 1) and self.drifting is None

    @property
    def table_varying(self) -> bool:
        """True when the node table changes in time or depth (a forecast table); the
        drifting vortices aside."""
        return not (self.times_s is None or self.times_s.size == 1) or self.layered

    @property
    def layered(self) -> bool:
        """True when the field changes with depth."""
        return self.depths_m is not None and self.depths_m.size > 1

    @property
    def varying(self) -> bool:
        """True when the field changes in time or depth (a forecast table, or a drifting
        vortex)."""
        return not self.steady or self.layered

    def drift_at(self, xy, t=None) -> np.ndarray:
        """The drifting vortices' current at points ``xy`` (..., 2), time ``t`` (s,
        broadcastable; None: 0): :func:`lamb_velocity` about the centres c_k + v_k t."""
        xy = np.asarray(xy, dtype=float)
        out = np.zeros(xy.shape[:-1] + (2,))
        if self.drifting is None:
            return out
        t = np.broadcast_to(np.asarray(0.0 if t is None else t, dtype=float), xy.shape[:-1])
        for x0, y0, g, d, vn, ve in self.drifting:
            # the vortex's frame: the still vortex at (x0, y0) seen from xy - v t
            rel = np.stack([xy[..., 0] - vn * t, xy[..., 1] - ve * t], axis=-1)
            out += lamb_velocity(rel, np.array([[x0, y0, g, d]]))
        return out

    @property
    def table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(times_s (nt,), depths_m (nz,), u (nt, nz, nx, ny), v): the whole field; a
        steady field is one time (0) and one depth (0)."""
        if self.u_table is None:
            return (np.zeros(1), np.zeros(1), self.u_north[None, None],
                    self.v_east[None, None])
        return self.times_s, self.depths_m, self.u_table, self.v_table

    @property
    def last_time_s(self) -> float:
        """Seconds from the departure of the table's last record (0 when steady); later
        times hold it."""
        return 0.0 if self.steady else float(self.times_s[-1])

    def layer(self, t=0.0, z=None) -> tuple[np.ndarray, np.ndarray]:
        """(u_north, v_east), each (nx, ny), at time ``t`` (s) and depth ``z`` (m; None:
        the top layer): linear in each between records/layers, clamped; the drifting
        vortices where they are at ``t``, at the nodes."""
        ts, zs, ut, vt = self.table
        kt, wt = axis_weights(ts, 0.0 if t is None else float(t))
        kz, wz = axis_weights(zs, zs[0] if z is None else float(z))
        kt, wt, kz, wz = int(kt), float(wt), int(kz), float(wz)
        kt1, kz1 = min(kt + 1, ts.size - 1), min(kz + 1, zs.size - 1)
        out = []
        for f in (ut, vt):
            early = f[kt, kz] + wz * (f[kt, kz1] - f[kt, kz])
            late = f[kt1, kz] + wz * (f[kt1, kz1] - f[kt1, kz])
            out.append(early + wt * (late - early))
        if self.drifting is not None:
            c = self.drift_at(self.node_xy, 0.0 if t is None else float(t))
            out = [out[0] + c[..., 0], out[1] + c[..., 1]]
        return out[0], out[1]

    def at(self, t=0.0, z=None) -> "CurrentField":
        """The steady field frozen at time ``t`` and depth ``z`` (None: the top layer)."""
        if not self.varying:
            return self
        u, v = self.layer(t, z)
        return CurrentField(self.x0, self.y0, self.dx, self.dy, u, v)

    def at_depth(self, z: float) -> "CurrentField":
        """The field with its depth fixed at ``z`` (one layer for the whole plan), still
        varying in time."""
        if not self.layered:
            return self
        ts, zs, ut, vt = self.table
        kz, wz = axis_weights(zs, float(z))
        kz, wz = int(kz), float(wz)
        kz1 = min(kz + 1, zs.size - 1)
        u = ut[:, kz] + wz * (ut[:, kz1] - ut[:, kz])
        v = vt[:, kz] + wz * (vt[:, kz1] - vt[:, kz])
        return replace(CurrentField.from_table(self.x0, self.y0, self.dx, self.dy, u[:, None],
                                               v[:, None], ts, np.array([float(z)])),
                       drifting=self.drifting)

    def shifted(self, dt_s: float) -> "CurrentField":
        """The same forecast for a departure ``dt_s`` seconds later (its time axis moved
        back by dt_s); steady fields are returned as they are."""
        if self.steady:
            return self
        out = self
        if self.u_table is not None:
            ts, zs, ut, vt = self.table
            out = CurrentField.from_table(self.x0, self.y0, self.dx, self.dy, ut, vt,
                                          ts - float(dt_s), zs)
        if self.drifting is not None:  # the centres where they are dt_s later
            d = self.drifting.copy()
            d[:, 0] += d[:, 4] * float(dt_s)
            d[:, 1] += d[:, 5] * float(dt_s)
            out = replace(out, drifting=d)
        return out

    # --- constructors -----------------------------------------------------------------
    @staticmethod
    def _chart_nodes(grid):
        """Node layout at the chart's cell centres: (x0, y0, dx, dy, nx, ny)."""
        from engine.frame import cell_centre_axes

        a = cell_centre_axes(grid)
        return a.x0, a.y0, a.dx, a.dy, a.nx, a.ny

    @classmethod
    def from_vortices(cls, vortices, grid, *, method: str = "numpy") -> "CurrentField":
        """Sum of Lamb vortices sampled at the chart's cell centres; a drifting one
        (``LambVortex.velocity`` not zero) is kept analytic in :attr:`drifting` (its
        centre moves: every backend evaluates it where it is at the time of passage).

        Args:
            vortices: sequence of :class:`LambVortex` (or an (n, 4) array).
            grid: ``maps.grid.OccupancyGrid`` giving the node layout.
            method: "numpy" (:func:`lamb_velocity`) or "taichi" (:func:`lamb_velocity_taichi`,
                Taichi initialised by the caller).
        """
        x0, y0, dx, dy, nx, ny = cls._chart_nodes(grid)
        xs = x0 + dx * np.arange(nx)
        ys = y0 + dy * np.arange(ny)
        if not isinstance(vortices, np.ndarray):
            vortices = list(vortices)
            moving = [v for v in vortices if getattr(v, "drifts", False)]
            if moving:
                still = cls.from_vortices([v for v in vortices if not v.drifts], grid,
                                          method=method)
                return replace(still, drifting=np.array(
                    [[v.x, v.y, v.strength, v.radius, *v.velocity] for v in moving]))
        if method == "numpy":
            return cls(x0, y0, dx, dy, *lamb_velocity_axes(xs, ys, vortices))
        if method != "taichi":
            raise ValueError(f"method must be 'numpy' or 'taichi', got {method!r}")
        nodes = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
        vel = lamb_velocity_taichi(nodes, vortices)
        return cls(x0, y0, dx, dy, vel[..., 0], vel[..., 1])

    @classmethod
    def uniform(cls, u_north: float, v_east: float, grid) -> "CurrentField":
        """The same current (u_north, v_east) m/s everywhere on the chart."""
        x0, y0, dx, dy, nx, ny = cls._chart_nodes(grid)
        return cls(x0, y0, dx, dy, np.full((nx, ny), float(u_north)),
                   np.full((nx, ny), float(v_east)))

    @classmethod
    def zeros(cls, grid) -> "CurrentField":
        """Still water."""
        return cls.uniform(0.0, 0.0, grid)

    # --- queries ----------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.u_north.shape  # type: ignore[return-value]

    @property
    def node_xy(self) -> np.ndarray:
        """(nx, ny, 2) NED positions of the nodes."""
        nx, ny = self.shape
        xs = self.x0 + self.dx * np.arange(nx)
        ys = self.y0 + self.dy * np.arange(ny)
        return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)

    @property
    def speed(self) -> np.ndarray:
        """(nx, ny) current speed at the nodes (m/s)."""
        return np.hypot(self.u_north, self.v_east)

    @property
    def max_speed(self) -> float:
        """Largest speed at any node, time and depth (m/s); interpolation never exceeds
        it."""
        top = (float(np.hypot(self.u_table, self.v_table).max()) if self.u_table is not None
               else float(self.speed.max()))
        if self.drifting is not None:  # a Lamb vortex's peak: 0.6382 G / (2 pi d) < this
            top += float(np.sum(LAMB_PEAK * np.abs(self.drifting[:, 2])
                                / (2.0 * np.pi * self.drifting[:, 3])))
        return top

    def sample(self, xy, z=None, t=None) -> np.ndarray:
        """The current at points ``xy`` (..., 2) at depths ``z`` and times ``t`` ->
        (..., 2) (u_north, v_east) in m/s: bilinear in (x, y), clamped at the outermost
        nodes.

        This is the one lookup every NumPy caller uses (the kernel's ``current_at`` and
        the refinement's interpolant mirror it). ``z`` (depth, m) and ``t`` (s from
        departure), broadcastable to ``xy``'s leading shape, are where and when the
        current is wanted; a steady, depth-uniform field does not read them (None is
        fine; None means t = 0 and the top layer).

        Index arithmetic (mirrored by the kernels): fi = clip((x - x0)/dx, 0, nx - 1),
        i0 = min(floor(fi), max(nx - 2, 0)), i1 = min(i0 + 1, nx - 1), ti = fi - i0; the
        same along y. Time and depth (a forecast table): :func:`axis_weights` on
        ``times_s`` and ``depths_m`` (clamped), the value the product of the weights of
        the 16 corners: trilinear in (x, y, t), linear in z.
        """
        xy = np.asarray(xy, dtype=float)
        if not self.table_varying:
            out = self._bilinear(xy[..., 0], xy[..., 1])
            if self.drifting is not None:
                out = out + self.drift_at(xy, t)
            return out
        shape = xy.shape[:-1]
        ts, zs, ut, vt = self.table
        t = np.broadcast_to(np.asarray(0.0 if t is None else t, dtype=float), shape)
        z = np.broadcast_to(np.asarray(zs[0] if z is None else z, dtype=float), shape)
        kt, wt = axis_weights(ts, t)
        kz, wz = axis_weights(zs, z)
        kt1 = np.minimum(kt + 1, ts.size - 1)
        kz1 = np.minimum(kz + 1, zs.size - 1)
        i0, i1, a, j0, j1, b = self._weights(xy[..., 0], xy[..., 1])
        out = np.zeros(shape + (2,))
        for k, f in enumerate((ut, vt)):
            acc = np.zeros(shape)
            for tk, wtk in ((kt, 1 - wt), (kt1, wt)):
                for zk, wzk in ((kz, 1 - wz), (kz1, wz)):
                    acc += wtk * wzk * ((1 - a) * (1 - b) * f[tk, zk, i0, j0]
                                        + (1 - a) * b * f[tk, zk, i0, j1]
                                        + a * (1 - b) * f[tk, zk, i1, j0]
                                        + a * b * f[tk, zk, i1, j1])
            out[..., k] = acc
        if self.drifting is not None:
            out = out + self.drift_at(xy, t)
        return out

    def _weights(self, x, y):
        """The clamped bilinear indices and weights (i0, i1, a, j0, j1, b) at x, y."""
        nx, ny = self.shape
        fi = np.clip((x - self.x0) / self.dx, 0.0, nx - 1.0)
        fj = np.clip((y - self.y0) / self.dy, 0.0, ny - 1.0)
        i0 = np.minimum(np.floor(fi).astype(np.int64), max(nx - 2, 0))
        j0 = np.minimum(np.floor(fj).astype(np.int64), max(ny - 2, 0))
        return (i0, np.minimum(i0 + 1, nx - 1), fi - i0, j0, np.minimum(j0 + 1, ny - 1),
                fj - j0)

    def _bilinear(self, x, y) -> np.ndarray:
        """Bilinear, clamped values of both components at x, y (same shape): (..., 2)."""
        i0, i1, ti, j0, j1, tj = self._weights(x, y)
        w00 = (1 - ti) * (1 - tj)
        w01 = (1 - ti) * tj
        w10 = ti * (1 - tj)
        w11 = ti * tj
        out = np.empty(np.broadcast_shapes(np.shape(ti), np.shape(tj)) + (2,))
        for k, f in enumerate((self.u_north, self.v_east)):
            out[..., k] = (w00 * f[i0, j0] + w01 * f[i0, j1] + w10 * f[i1, j0]
                           + w11 * f[i1, j1])
        return out

    def sample_tensor(self, xs, ys) -> np.ndarray:
        """:meth:`sample` at every (xs[a], ys[b]): (len(xs), len(ys), 2), same numbers
        (used by the reference planner for its edges)."""
        xs = np.asarray(xs, dtype=float).reshape(-1)
        ys = np.asarray(ys, dtype=float).reshape(-1)
        return self._bilinear(xs[:, None], ys[None, :])
