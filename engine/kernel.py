"""The search's population-cost kernel: docs/model.md for a whole DE generation in one
Taichi launch, compiled once per process.

Every size is a run-time value: samples S, control points K, timed-chord stride m,
obstacle count and table length, chart and current-field shapes, population P. They
arrive as array shapes and in the integer parameter vector ``ip``; the world's numbers
(vehicle limits, penalty weights, field origins and spacings) in the float parameter
vector ``fp``. The kernel therefore compiles once per process (and loads from Taichi's
offline cache in later processes): a new goal, route length, control-point count, world
or start/goal costs no compile. :class:`engine.fitness.TaichiFitness` fills the arrays.

The kernel reads top to bottom in stages, each a small ``@ti.func``:

* :func:`current_at` -- the current at (x, y, z, t): the one current lookup of the kernel;
* :func:`spline_at` -- a sample of a member's B-spline (banded basis);
* :func:`chord` -- the kinematics of a timed chord: ground speed, time, body velocities,
  and its segment penalties (current, surge, sway, pitch);
* :func:`turn` -- the yaw rate at a sample between its two sample-to-sample segments;
* :func:`sample_check` -- depth, land and obstacles at a sample at its time of passage;
* :func:`chord_is_clear` -- whether a bound proves a chord's inner samples clear, so that
  their checks can be skipped with the numbers unchanged;
* :func:`member_cost` -- one member: the stages along its path, with an early stop once
  its cost is sure to exceed its bound.

Penalties apply the rows of :data:`engine.constraints.CONSTRAINTS` through
:func:`excess` (the row's limits and weight from ``fp``); :data:`IMPLEMENTS` lists the
rows this kernel computes and is checked against the table.

Exactness of the shortcuts (each keeps the numbers of the full evaluation):

* trigonometry only where an excess is possible: the pitch atan2 only where |dz| >
  tan(pitch limit) x horizontal length, the yaw atan2 only where the cosine of the turn
  is below a bound of cos(limit x mean dt);
* lookups skipped under Lipschitz bounds: the clearance is looked up only where the last
  looked-up value minus kx |dx| + ky |dy| since could reach the safety distance; a moving
  obstacle's table only where the gap to its edge at the last lookup, less the distance
  moved and (top speed + growth) x the time elapsed, could reach 0; a whole chord's inner
  samples only where its reach (:func:`engine.fitness.chord_reach_weights`) keeps depth,
  land and every obstacle clear;
* early stop: every term is >= 0, and the rest of the path takes at least its straight
  distance to the goal at V + the fastest current, so once a member's cost so far plus
  that is above its bound (the parent's cost in DE) it is sure to lose Eq. 10's
  comparison; it stops with that lower bound of its cost, still above the bound
  (``out[p, 4] = 0``).

Floats are f64 (a position 10 km from the origin has millimetre resolution in f32).
"""


from engine import constraints as C


class _Layout:
    """Named slots of a parameter vector: ``layout.NAME`` is its index."""

    def __init__(self, *names: str):
        self.names = names
        for i, name in enumerate(names):
            setattr(self, name, i)
        self.size = len(names)


FP = _Layout("V", "SLOW_V", "CLR_X0", "INV_RES", "KX", "KY", "KMAX", "LAND_SKIP",
             "CUR_X0", "CUR_Y0", "INV_CDX", "INV_CDY", "INV_ODT", "OBS_SPEED", "TAN_PITCH",
             "W_HIT", "TOP_SPEED", "Z_SAFE", "LIMITS")
"""Float parameters; ``Z_SAFE`` the shallowest upper depth limit anywhere (depth_max, or
the seafloor's shallowest node); from ``LIMITS`` on, (lower, upper, weight) of every
table row."""

IP = _Layout("S", "K", "M", "N_CHORDS", "BAND", "H", "W", "NX", "NY", "N_OBS", "N_STATIC",
             "N_T", "CNT", "CNZ", "FLOOR", "N_DRIFT")
"""Integer parameters: samples, control points, samples per timed chord, chords, chart
rows/cols, current nodes along x/y, obstacles (the static ones first in the table),
obstacle table times, the current's times and depths (1 and 1: steady, depth-uniform; the
axes then follow the N_FP float parameters in ``fp``: times, then depths), and whether a
seafloor depth limit follows the clearance in ``clr`` (1) or depth_max holds everywhere
(0), and the drifting vortices (their rows x, y, G, d, v_north, v_east follow the current's
axes in ``fp``)."""

N_FP = FP.LIMITS + 3 * len(C.CONSTRAINTS)

BAND_MAX = 6
"""Widest basis band the kernel takes: B-spline orders up to 6 (docs/scenario.md)."""

NO_LIMIT = 1.0e300
"""Stands for an absent limit (+-) and for "no bound" on a member's cost; finite, so that
no infinity meets the kernel's fast-math arithmetic."""

IMPLEMENTS = ("depth", "surge", "sway", "pitch", "yaw_rate", "land", "obstacle", "current")
C.check_covers("engine.kernel", IMPLEMENTS)

DEPTH, SURGE, SWAY, PITCH, YAW, LAND, OBST, CURRENT = (C.INDEX[n] for n in IMPLEMENTS)


def _check_shortcut_shapes() -> None:
    """The shortcuts read the limits as the table gives them: land a lower bound only,
    pitch, yaw rate, sway, obstacle and current an upper bound only."""
    for name in ("land",):
        row = C.by_name(name)
        assert row.lower is not None and row.upper is None, name
    for name in ("pitch", "yaw_rate", "sway", "obstacle", "current"):
        row = C.by_name(name)
        assert row.lower is None and row.upper is not None, name


_check_shortcut_shapes()

_KERNEL: dict = {}


def population_cost_kernel():
    """The compiled-once kernel (built on first use; Taichi must be initialised with f64
    as the default float, ``engine.backend.init_taichi``).

    ``kernel(ctrl, rover, bound, out, spread, fp, ip, basis, first, reach, rfirst, clr,
    cur, otab, legs, serial)``:

    * ctrl (P, K, 3): every member's control polygon, start and goal included;
    * rover (n_obs,): a radius per obstacle replacing its table's (< 0: the table's);
    * bound (P,): stop a member once its cost is sure to exceed this (NO_LIMIT: never);
    * out (P, 5): cost, penalty, travel time, hit count, complete (1) or stopped (0; then
      the cost is a lower bound above ``bound`` and the rest partial);
    * spread: member p runs at iteration p x spread of a parallel loop of P x spread;
    * fp (N_FP,), ip (IP.size,): see :data:`FP`, :data:`IP`;
    * basis (S, BAND_MAX), first (S,): the banded B-spline basis, sample s = sum_k
      basis[s, k] ctrl[first[s] + k] (rows zero-padded; see
      :func:`engine.fitness.path_parameters`);
    * reach (n_chords, wr), rfirst (n_chords,): the banded chord-reach weights;
    * clr (H, W): the clearance field, row i ascending north (node x = (i + 0.5) res);
      with a seafloor (``ip[IP.FLOOR]`` = 1) (2 H, W): rows H.. are the seafloor's depth
      limit on the same nodes (``engine.seafloor.DepthLimitField.limit_north_up``);
    * cur (nt nz nx, ny) of (u_north, v_east) vectors: the current's nodes, time- and
      depth-major (a steady, depth-uniform field: (nx, ny));
    * otab (n_obs, n_t, 3): obstacle x, y, R at t_k = k dt, the static (constant) rows
      first (``ip[IP.N_STATIC]`` of them);
    * legs (P, K): scratch (each member's control-polygon legs |dx| + |dy|);
    * serial (compile-time): run the member loop on the calling thread. The only
      argument compiled in: a process compiles the kernel at most twice (serial for
      DE-sized populations, parallel for large ones and on a GPU).
    """
    k = _KERNEL.get("cost")
    if k is None:
        k = _KERNEL["cost"] = _build()
    return k


def _build():
    import taichi as ti

    f64, i32 = ti.f64, ti.i32
    nd1 = ti.types.ndarray(dtype=f64, ndim=1)
    nd2 = ti.types.ndarray(dtype=f64, ndim=2)
    nd3 = ti.types.ndarray(dtype=f64, ndim=3)
    ni1 = ti.types.ndarray(dtype=i32, ndim=1)
    tmpl = ti.template()

    # --- the constraint table's limits and weights -------------------------------------
    @ti.func
    def over(fp: tmpl, k: tmpl, q):
        """Row k's excess of quantity q: max(0, lower - q) + max(0, q - upper)."""
        return (ti.max(0.0, fp[FP.LIMITS + 3 * k] - q)
                + ti.max(0.0, q - fp[FP.LIMITS + 3 * k + 1]))

    @ti.func
    def excess(fp: tmpl, k: tmpl, q):
        """Row k's penalty term for quantity q: weight x excess."""
        return fp[FP.LIMITS + 3 * k + 2] * (ti.max(0.0, fp[FP.LIMITS + 3 * k] - q)
                                            + ti.max(0.0, q - fp[FP.LIMITS + 3 * k + 1]))

    # --- lookups ---------------------------------------------------------------------------
    @ti.func
    def cell(x, x0, inv_dx, n):
        """Clamped linear-interpolation index along one axis of n nodes at x0 + i dx:
        (i0, i1, weight of i1); f >= 0, so the integer cast is the floor."""
        f = ti.min(ti.max((x - x0) * inv_dx, 0.0), n - 1.0)
        i0 = ti.min(ti.cast(f, i32), ti.max(n - 2, 0))
        return i0, ti.min(i0 + 1, n - 1), f - i0

    @ti.func
    def lerp2(f00, f01, f10, f11, a, b):
        """Bilinear blend of a cell's corner values: weights a along i, b along j."""
        f0 = f00 + b * (f01 - f00)
        return f0 + a * ((f10 + b * (f11 - f10)) - f0)

    @ti.func
    def clearance_at(clr: tmpl, fp: tmpl, ip: tmpl, x, y):
        """Bilinear clearance at (x, y), nodes at the cell centres (OccupancyGrid's)."""
        i0, i1, a = cell(x, fp[FP.CLR_X0], fp[FP.INV_RES], ip[IP.H])
        j0, j1, b = cell(y, fp[FP.CLR_X0], fp[FP.INV_RES], ip[IP.W])
        return lerp2(clr[i0, j0], clr[i0, j1], clr[i1, j0], clr[i1, j1], a, b)

    @ti.func
    def floor_at(clr: tmpl, fp: tmpl, ip: tmpl, x, y):
        """The seafloor's bilinear depth limit at (x, y): rows H.. of ``clr``, the
        clearance's nodes (DepthLimitField.at)."""
        H = ip[IP.H]
        i0, i1, a = cell(x, fp[FP.CLR_X0], fp[FP.INV_RES], H)
        j0, j1, b = cell(y, fp[FP.CLR_X0], fp[FP.INV_RES], ip[IP.W])
        return lerp2(clr[H + i0, j0], clr[H + i0, j1], clr[H + i1, j0], clr[H + i1, j1], a, b)

    @ti.func
    def axis_at(fp: tmpl, base, n, q):
        """Linear interpolation on the ascending nodes fp[base .. base + n - 1] at q, as
        engine.current.axis_weights: q clamped to the first/last node, k the last node
        <= q (at most n - 2, by bisection), weight w of node k + 1; one node: (0, 0, 0)."""
        k = 0
        w = 0.0
        if n > 1:
            qc = ti.min(ti.max(q, fp[base]), fp[base + n - 1])
            lo, hi = 0, n - 2
            while lo < hi:
                mid = (lo + hi + 1) // 2
                if fp[base + mid] <= qc:
                    lo = mid
                else:
                    hi = mid - 1
            k = lo
            w = (qc - fp[base + k]) / (fp[base + k + 1] - fp[base + k])
        return k, ti.min(k + 1, n - 1), w

    @ti.func
    def current_at(cur: tmpl, fp: tmpl, ip: tmpl, x, y, z, t):
        """The current (u_north, v_east) at (x, y), depth z, time t, as
        CurrentField.sample: bilinear in x, y, clamped; for a forecast table (more than
        one time or depth: ``ip[IP.CNT]``, ``ip[IP.CNZ]``, the axes in ``fp`` after
        N_FP) linear in t and in z between the four bilinear layers around (t, z)
        (trilinear in x, y, t, linear in depth). ``cur`` rows are (time, depth, x)
        flattened: row (kt nz + kz) nx + i."""
        i0, i1, a = cell(x, fp[FP.CUR_X0], fp[FP.INV_CDX], ip[IP.NX])
        j0, j1, b = cell(y, fp[FP.CUR_Y0], fp[FP.INV_CDY], ip[IP.NY])
        nt, nz = ip[IP.CNT], ip[IP.CNZ]
        c = ti.Vector([0.0, 0.0], dt=f64)
        if nt == 1 and nz == 1:
            c = lerp2(cur[i0, j0], cur[i0, j1], cur[i1, j0], cur[i1, j1], a, b)  # (2,) vectors
        else:
            nx = ip[IP.NX]
            k0, k1, wt = axis_at(fp, N_FP, nt, t)
            z0, z1, wz = axis_at(fp, N_FP + nt, nz, z)
            r00, r01 = (k0 * nz + z0) * nx, (k0 * nz + z1) * nx
            r10, r11 = (k1 * nz + z0) * nx, (k1 * nz + z1) * nx
            c00 = lerp2(cur[r00 + i0, j0], cur[r00 + i0, j1], cur[r00 + i1, j0],
                        cur[r00 + i1, j1], a, b)
            c01 = lerp2(cur[r01 + i0, j0], cur[r01 + i0, j1], cur[r01 + i1, j0],
                        cur[r01 + i1, j1], a, b)
            c10 = lerp2(cur[r10 + i0, j0], cur[r10 + i0, j1], cur[r10 + i1, j0],
                        cur[r10 + i1, j1], a, b)
            c11 = lerp2(cur[r11 + i0, j0], cur[r11 + i0, j1], cur[r11 + i1, j0],
                        cur[r11 + i1, j1], a, b)
            c = lerp2(c00, c01, c10, c11, wt, wz)
        # the drifting vortices, analytic, where they are at t (engine.current.lamb_velocity)
        base = N_FP + nt + nz
        for k in range(ip[IP.N_DRIFT]):
            r = base + 6 * k
            ddx = x - (fp[r] + fp[r + 4] * t)
            ddy = y - (fp[r + 1] + fp[r + 5] * t)
            d2 = fp[r + 3] * fp[r + 3]
            q = (ddx * ddx + ddy * ddy) / d2
            factor = 1.0 - 0.5 * q
            if q >= 1.0e-8:
                factor = (1.0 - ti.exp(-q)) / q
            kk = fp[r + 2] / (2.0 * ti.math.pi * d2) * factor
            c[0] += kk * ddy
            c[1] -= kk * ddx
        return c[0], c[1]

    vec3 = ti.types.vector(3, f64)
    rows = ti.types.ndarray(dtype=ti.types.vector(BAND_MAX, f64), ndim=1)
    pairs = ti.types.ndarray(dtype=ti.types.vector(2, f64), ndim=2)

    @ti.func
    def point(ctrl: tmpl, p, k):
        """Member p's control point k, or zeros past the polygon's end."""
        v = vec3(0.0)
        if k < ctrl.shape[1]:
            v = vec3(ctrl[p, k, 0], ctrl[p, k, 1], ctrl[p, k, 2])
        return v

    @ti.func
    def spline_point(ctrl: tmpl, basis: tmpl, first: tmpl, band, p, s):
        """Sample s of member p's spline from the control points in memory (the chords'
        vertices: one per chord)."""
        b = basis[s]
        j = first[s]
        pos = vec3(0.0)
        for k in range(ti.max(band, 4)):  # a band <= 4 sits in 4 columns from first[s]
            pos += b[k] * point(ctrl, p, j + k)
        return pos

    @ti.func
    def spline_at(ctrl: tmpl, basis: tmpl, first: tmpl, band, p, s, wj, w0, w1, w2, w3):
        """Sample s of member p's spline: sum_k basis[s][k] ctrl[p, first[s] + k] (Eq. 4).

        (wj, w0..w3): a cursor, the window of control points wj .. wj + 3 last used. Where
        the band is at most 4 wide (cubic and lower orders) the window is moved forward
        to first[s] and read from registers, so one cursor must be asked for samples in
        increasing order; wider bands read the control points from memory.
        Returns (sample (x, y, z), wj, w0, w1, w2, w3)."""
        b = basis[s]  # the row's weights, zero-padded to BAND_MAX
        j = first[s]
        pos = vec3(0.0)
        if band <= 4:
            while wj < j:  # (first[s] <= K - 4 here: the window stays in the polygon)
                w0, w1, w2 = w1, w2, w3
                wj += 1
                w3 = vec3(ctrl[p, wj + 3, 0], ctrl[p, wj + 3, 1], ctrl[p, wj + 3, 2])
            pos = b[0] * w0 + b[1] * w1 + b[2] * w2 + b[3] * w3
        else:
            for k in range(band):
                pos += b[k] * point(ctrl, p, j + k)
        return pos, wj, w0, w1, w2, w3

    @ti.func
    def obstacle_gap(otab: tmpl, fp: tmpl, ip: tmpl, j, x, y, t, r_over):
        """|p - o_j(t)| - R_j(t) for obstacle j of the table (R replaced by r_over when
        >= 0)."""
        k0, k1, w = cell(t, 0.0, fp[FP.INV_ODT], ip[IP.N_T])
        ox = (1.0 - w) * otab[j, k0, 0] + w * otab[j, k1, 0]
        oy = (1.0 - w) * otab[j, k0, 1] + w * otab[j, k1, 1]
        r = (1.0 - w) * otab[j, k0, 2] + w * otab[j, k1, 2]
        if r_over >= 0.0:
            r = r_over
        return ti.sqrt((x - ox) * (x - ox) + (y - oy) * (y - oy)) - r

    @ti.func
    def obstacles_at(otab: tmpl, fp: tmpl, ip: tmpl, rover: tmpl, x, y, t, static, moving,
                     sgap, mgap):
        """The static obstacles (table rows 0 .. n_static - 1) if ``static``, the moving
        ones if ``moving``, at (x, y) at time t: (smallest gap |p - o_j| - R_j of each
        class looked up (the bound passed in otherwise), summed intrusion max(0, -gap))."""
        n_static = ip[IP.N_STATIC]
        s_least, m_least = NO_LIMIT, NO_LIMIT
        intrusion = 0.0
        for j in range(ti.select(static, 0, n_static), ti.select(moving, ip[IP.N_OBS], n_static)):
            gap = obstacle_gap(otab, fp, ip, j, x, y, t, rover[j])
            if j < n_static:
                s_least = ti.min(s_least, gap)
            else:
                m_least = ti.min(m_least, gap)
            if gap < 0.0:
                intrusion -= gap
        return ti.select(static, s_least, sgap), ti.select(moving, m_least, mgap), intrusion

    # --- stages ----------------------------------------------------------------------------
    @ti.func
    def chord(cur: tmpl, fp: tmpl, ip: tmpl, x, y, z, xe, ye, ze, t, ch, sh):
        """The timed chord from (x, y, z) to (xe, ye, ze), entered at time t with heading
        (ch, sh) = (cos, sin) psi: (duration, new heading (cos, sin), penalty of the
        segment rows: current, surge, sway, pitch).

        Exact ground speed s = c.e + sqrt(V^2 - |c x e|^2) in the current at the chord's
        midpoint, the unflyable rule, and the body velocities without trigonometry: the
        surge is e . (s e - c) (the track axis is e, vertical and zero-length chords
        included), the sway -sin(psi) w_x + cos(psi) w_y."""
        V = fp[FP.V]
        dx, dy, dz = xe - x, ye - y, ze - z
        hh = dx * dx + dy * dy
        horiz = ti.sqrt(hh)
        Ls = ti.sqrt(hh + dz * dz)
        pos = Ls > 0.0  # zero length: the kept heading
        inv_L = 1.0 / ti.select(pos, Ls, 1.0)
        ex = ti.select(pos, dx * inv_L, ch)
        ey = ti.select(pos, dy * inv_L, sh)
        ez = ti.select(pos, dz * inv_L, 0.0)
        cn, ce = current_at(cur, fp, ip, 0.5 * (xe + x), 0.5 * (ye + y), 0.5 * (ze + z), t)
        cdot = cn * ex + ce * ey
        disc = V * V - (cn * cn + ce * ce - cdot * cdot)
        sg = cdot + ti.sqrt(ti.max(disc, 0.0))
        fly = (disc >= 0.0) & (sg > 0.0)
        sg = ti.select(fly, sg, fp[FP.SLOW_V])
        acc = excess(fp, CURRENT, ti.select(fly, 0.0, Ls))
        dtn = Ls / sg
        hpos = horiz > 0.0  # track frame: the heading carried over a vertical chord
        inv_h = 1.0 / ti.select(hpos, horiz, 1.0)
        chn = ti.select(hpos, dx * inv_h, ch)
        shn = ti.select(hpos, dy * inv_h, sh)
        wx, wy, wz = sg * ex - cn, sg * ey - ce, sg * ez
        u = ex * wx + ey * wy + ez * wz
        u = ti.select(fly, ti.min(u, V), u)  # |(u, v, w)| = V: no rounding above it
        v = -shn * wx + chn * wy
        acc += excess(fp, SURGE, u)
        acc += excess(fp, SWAY, ti.abs(v))
        if ti.abs(dz) > fp[FP.TAN_PITCH] * horiz:  # |theta| over the limit is possible
            acc += excess(fp, PITCH, ti.abs(ti.atan2(-dz, horiz)))
        return dtn, chn, shn, acc

    @ti.func
    def turn_threshold(fp: tmpl, mdt):
        """For turns over mean time mdt: (k^2, every turn is tested), k = 1 - q^2/2 +
        q^4/24, q = rate limit x mdt (see :func:`turn`); once per chord, not per sample."""
        rmax = fp[FP.LIMITS + 3 * YAW + 1]
        q2 = (rmax * mdt) * (rmax * mdt)
        k = 1.0 - 0.5 * q2 + q2 * q2 / 24.0
        return k * k, k <= 0.0

    @ti.func
    def turn(fp: tmpl, ax, ay, aa, bx, by, bb, mdt, k2, always):
        """Yaw-rate penalty between the horizontal directions a = (ax, ay) and b = (bx, by)
        (|a|^2 = aa, |b|^2 = bb, any lengths) over mean time mdt: wrap(dpsi) / mdt.
        atan2 runs only where cos(dpsi) < k = 1 - q^2/2 + q^4/24, q = rate limit x mdt
        (elsewhere cos(dpsi) >= k >= cos(q): |dpsi| <= q, no excess), tested without a
        square root: a.b < 0, or (a.b)^2 < k^2 |a|^2 |b|^2 (``k2``, ``always``:
        :func:`turn_threshold`)."""
        dot = ax * bx + ay * by
        acc = 0.0
        if mdt > 0.0 and (always or dot < 0.0 or dot * dot < k2 * aa * bb):
            dpsi = ti.atan2(ax * by - ay * bx, dot)
            acc = excess(fp, YAW, ti.abs(dpsi / mdt))
        return acc

    @ti.func
    def sample_check(clr: tmpl, otab: tmpl, fp: tmpl, ip: tmpl, rover: tmpl, x, y, z, t,
                     inside, clb, sgap, mgap):
        """Depth, land and obstacle penalties of one sample (x, y, z) passed at time t.

        Lookups are skipped where a bound proves there is no excess (the numbers do not
        change): the depth where ``inside`` (every control point within the depth
        limits, so the whole spline is), and the clearance, the static obstacles and the
        moving ones where their lower bounds carried from the last lookup (already
        lowered by what the path moved since) ``clb``, ``sgap``, ``mgap`` stay above the
        limit. Returns (penalty, hit 0/1, clb, sgap, mgap)."""
        acc = 0.0
        if not inside:
            if ip[IP.FLOOR]:  # the upper limit is the seafloor's here (<= depth_max)
                acc = fp[FP.LIMITS + 3 * DEPTH + 2] * (
                    ti.max(0.0, fp[FP.LIMITS + 3 * DEPTH] - z)
                    + ti.max(0.0, z - floor_at(clr, fp, ip, x, y)))
            else:
                acc = excess(fp, DEPTH, z)
        hit = 0
        if clb <= fp[FP.LAND_SKIP]:
            c_here = clearance_at(clr, fp, ip, x, y)
            clb = c_here
            land = over(fp, LAND, c_here)
            if land > 0.0:
                acc += fp[FP.LIMITS + 3 * LAND + 2] * land
                hit = 1
        osum = 0.0  # intrusion into every obstacle, summed
        look_static, look_moving = sgap <= 1e-6, mgap <= 1e-6
        if look_static or look_moving:
            sgap, mgap, osum = obstacles_at(otab, fp, ip, rover, x, y, t, look_static,
                                            look_moving, sgap, mgap)
        if osum > 0.0:
            acc += excess(fp, OBST, osum)
            hit = 1
        return acc, hit, clb, sgap, mgap

    @ti.func
    def chord_is_clear(clr: tmpl, otab: tmpl, fp: tmpl, ip: tmpl, rover: tmpl, reach_w: tmpl,
                       rfirst: tmpl, legs: tmpl, p, c, x, y, t, dtn, inside, clb, sgap, mgap):
        """Whether every sample of chord c (first vertex (x, y), the last sample checked,
        at time t; duration dtn) is proven clear of depth, land and obstacle excess: each
        lies within reach = sum_i reach_w[c, i] legs[p, i] of the vertex (|dx| + |dy|). A
        bound too low to decide is refreshed by a lookup at the vertex.
        Returns (clear 0/1, clb, sgap, mgap)."""
        reach = 0.0
        i0 = rfirst[c]
        for i in range(reach_w.shape[1]):
            reach += reach_w[c, i] * legs[p, i0 + i]
        reach = reach * (1.0 + 1e-9) + 1e-9
        if clb - fp[FP.KMAX] * reach <= fp[FP.LAND_SKIP]:
            clb = clearance_at(clr, fp, ip, x, y)
        moving_room = reach + fp[FP.OBS_SPEED] * dtn
        look_static, look_moving = sgap - reach <= 1e-6, mgap - moving_room <= 1e-6
        if look_static or look_moving:
            sgap, mgap, _ = obstacles_at(otab, fp, ip, rover, x, y, t, look_static,
                                         look_moving, sgap, mgap)
        clear = 0
        if (inside and clb - fp[FP.KMAX] * reach > fp[FP.LAND_SKIP] and sgap - reach > 1e-6
                and mgap - moving_room > 1e-6):
            clear = 1
        return clear, clb, sgap, mgap

    @ti.func
    def member_cost(ctrl: tmpl, rover: tmpl, bound: tmpl, fp: tmpl, ip: tmpl, basis: tmpl,
                    first: tmpl, reach_w: tmpl, rfirst: tmpl, clr: tmpl, cur: tmpl,
                    otab: tmpl, legs: tmpl, p):
        """Member p's (time, penalty, hits, complete): its chords in order, then each
        chord's samples, at their times of passage."""
        K, m, n_chords = ip[IP.K], ip[IP.M], ip[IP.N_CHORDS]
        inv_m = 1.0 / m
        thr = bound[p] * (1.0 + 1e-9) + 1e-9  # stop once the cost so far is above this
        # |dx| + |dy| of each control-polygon leg; whether every control point lies in
        # the depth limits (then the whole spline does: the convex hull), the upper one
        # the shallowest anywhere (Z_SAFE: depth_max, or the seafloor's shallowest node)
        inside = 1
        for k in range(K):
            if k + 1 < K:
                legs[p, k] = (ti.abs(ctrl[p, k + 1, 0] - ctrl[p, k, 0])
                              + ti.abs(ctrl[p, k + 1, 1] - ctrl[p, k, 1]))
            if (ctrl[p, k, 2] < fp[FP.LIMITS + 3 * DEPTH]
                    or ctrl[p, k, 2] > fp[FP.Z_SAFE]):
                inside = 0
        tot = 0.0  # penalty
        nh = 0  # samples with land or obstacle excess
        # lower bounds, at the last checked sample, on the clearance and on the gaps to
        # the static and to the moving obstacles (none yet)
        clb, sgap, mgap = -NO_LIMIT, -NO_LIMIT, -NO_LIMIT
        t = 0.0  # time of passage of the chord's first vertex
        xf, yf, tf = 0.0, 0.0, 0.0  # the last checked sample and its time
        ch, sh = 1.0, 0.0  # heading of the last chord (psi = 0 before the first)
        # the yaw rate is judged at every sample on the sample-to-sample headings: the
        # last sample, its segment's heading and duration (its chord's dt / m)
        px, py = 0.0, 0.0
        pcx, pcy, pnn, pdt = 1.0, 0.0, 1.0, 0.0  # its direction, |.|^2, duration
        have_prev = 0
        # a cursor over the samples between the chords' vertices
        band = ip[IP.BAND]
        sj = first[0]
        s0, s1, s2, s3 = (point(ctrl, p, sj), point(ctrl, p, sj + 1), point(ctrl, p, sj + 2),
                          point(ctrl, p, sj + 3))
        # sample 0 is the start (the clamped spline begins on its first control point)
        xv, yv, zv = ctrl[p, 0, 0], ctrl[p, 0, 1], ctrl[p, 0, 2]
        complete = 1
        rest = 0.0  # a lower bound on the time still to go where the member stopped
        for c in range(n_chords):
            x, y, z = xv, yv, zv
            ve = spline_point(ctrl, basis, first, band, p, (c + 1) * m)
            xe, ye, ze = ve[0], ve[1], ve[2]
            dtn, ch, sh, acc = chord(cur, fp, ip, x, y, z, xe, ye, ze, t, ch, sh)
            tot += acc
            # the chord's samples (sample 0 too, on the first), passed at t + dtn j / m;
            # the inner ones' checks are skipped where a bound proves them clear
            j_check = 0 if c == 0 else 1
            if m > 1 and c > 0:
                clear, clb, sgap, mgap = chord_is_clear(clr, otab, fp, ip, rover, reach_w,
                                                        rfirst, legs, p, c, x, y, t, dtn,
                                                        inside, clb, sgap, mgap)
                if clear:
                    j_check = m
            dts = dtn * inv_m  # each sample-to-sample segment's share of the chord's time
            # the turns' thresholds: at the chord's first vertex (mean of the last chord's
            # segment and this one's) and between its own segments
            k2_edge, all_edge = turn_threshold(fp, 0.5 * (pdt + dts))
            k2_in, all_in = turn_threshold(fp, dts)
            for j in range(0 if c == 0 else 1, m + 1):
                xs, ys, zs = xe, ye, ze
                ts = t + dtn
                if j < m:
                    vs, sj, s0, s1, s2, s3 = spline_at(ctrl, basis, first, band, p, c * m + j,
                                                       sj, s0, s1, s2, s3)
                    xs, ys, zs = vs[0], vs[1], vs[2]
                    ts = t + dtn * (j * inv_m)
                if c > 0 or j > 0:
                    # the previous sample's turn, between its segment and this one
                    sdx, sdy = xs - px, ys - py
                    snn = sdx * sdx + sdy * sdy
                    if snn == 0.0:  # no horizontal extent: the kept heading
                        sdx, sdy, snn = pcx, pcy, pnn
                    if have_prev:
                        if j == 1:
                            tot += turn(fp, pcx, pcy, pnn, sdx, sdy, snn, 0.5 * (pdt + dts),
                                        k2_edge, all_edge)
                        else:
                            tot += turn(fp, pcx, pcy, pnn, sdx, sdy, snn, dts, k2_in, all_in)
                    pcx, pcy, pnn, pdt = sdx, sdy, snn, dts
                    have_prev = 1
                px, py = xs, ys
                if j >= j_check:
                    # the bounds fall by what the path moved since the last checked
                    # sample: clearance by kx |dx| + ky |dy|, a gap by |dx| + |dy|, a
                    # moving obstacle's also by (its speed + growth) x the time
                    adx, ady = ti.abs(xs - xf), ti.abs(ys - yf)
                    a2, h2, clb, sgap, mgap = sample_check(
                        clr, otab, fp, ip, rover, xs, ys, zs, ts, inside,
                        clb - (fp[FP.KX] * adx + fp[FP.KY] * ady), sgap - (adx + ady),
                        mgap - (adx + ady) - fp[FP.OBS_SPEED] * (ts - tf))
                    tot += a2
                    nh += h2
                    xf, yf, tf = xs, ys, ts
            t += dtn
            xv, yv, zv = xe, ye, ze
            # every term is >= 0, and the rest of the path takes at least its straight
            # distance to the goal at the top ground speed (V + the fastest current):
            # once that is above the bound the member is sure to lose; it stops with a
            # cost still above the bound
            if c + 1 < n_chords:
                gx, gy, gz = xe - ctrl[p, K - 1, 0], ye - ctrl[p, K - 1, 1], ze - ctrl[p, K - 1, 2]
                rest = ti.sqrt(gx * gx + gy * gy + gz * gz) / fp[FP.TOP_SPEED]
                if t + (tot + fp[FP.W_HIT] * nh) + rest > thr:
                    complete = 0
                    break
        tot += fp[FP.W_HIT] * nh
        return t, tot, nh, complete, rest

    @ti.kernel
    def population_cost(ctrl: nd3, rover: nd1, bound: nd1, out: nd2, spread: i32, fp: nd1,
                        ip: ni1, basis: rows, first: ni1, reach_w: nd2, rfirst: ni1, clr: nd2,
                        cur: pairs, otab: nd3, legs: nd2, serial: ti.template()):
        # member p at iteration p * spread of a loop of P * spread (Taichi's CPU backend
        # hands each thread >= 512 iterations: spread > 1 puts a small population on
        # several threads)
        P = ctrl.shape[0]
        ti.loop_config(serialize=serial)
        for q in range(P * spread):
            if q % spread == 0:
                p = q // spread
                t, tot, nh, complete, rest = member_cost(ctrl, rover, bound, fp, ip, basis,
                                                         first, reach_w, rfirst, clr, cur,
                                                         otab, legs, p)
                out[p, 0] = t + tot + ti.select(complete, 0.0, rest)
                out[p, 1] = tot
                out[p, 2] = t
                out[p, 3] = nh
                out[p, 4] = complete

    return population_cost


# --- compiling once, and before it is needed -----------------------------------------------
def cache_dir() -> str:
    """Taichi's offline cache folder: TI_OFFLINE_CACHE_FILE_PATH, else Taichi's default."""
    import os

    return os.environ.get("TI_OFFLINE_CACHE_FILE_PATH") or os.path.expanduser(
        os.path.join("~", ".cache", "taichi", "ticache"))


def _marker(arch: str) -> str:
    """A file beside Taichi's cache saying this kernel (this source, this Taichi, this
    backend) was compiled into it."""
    import hashlib
    import os
    from importlib.metadata import PackageNotFoundError, version

    try:
        ti_version = version("taichi")
    except PackageNotFoundError:
        ti_version = "?"
    with open(__file__, "rb") as fh:
        digest = hashlib.sha256(fh.read() + ti_version.encode() + arch.encode()).hexdigest()
    return os.path.join(cache_dir(), f"auv-de-planner-kernel-{digest[:16]}.done")


def is_cached(arch: str = "cpu") -> bool:
    """Whether an earlier process compiled this kernel into the offline cache (a hint: a
    cache Taichi has since cleaned only costs a compile)."""
    import os

    return os.path.exists(_marker(arch))


def _dummy_args(serial: bool = True):
    """A tiny problem with the argument types TaichiFitness uses: enough to compile."""
    import numpy as np

    P, K, S = 2, 4, 5
    ip = np.zeros(IP.size, dtype=np.int32)
    for name, v in dict(S=S, K=K, M=4, N_CHORDS=1, BAND=4, H=2, W=2, NX=2, NY=2, N_OBS=0,
                        N_STATIC=0, N_T=1, CNT=1, CNZ=1, FLOOR=0, N_DRIFT=0).items():
        ip[getattr(IP, name)] = v
    fp = np.zeros(N_FP + 2)
    fp[FP.V] = fp[FP.INV_RES] = fp[FP.INV_CDX] = fp[FP.INV_CDY] = fp[FP.INV_ODT] = 1.0
    fp[FP.TOP_SPEED] = 1.0
    basis = np.zeros((S, BAND_MAX))
    basis[:, 0] = 1.0
    return (np.zeros((P, K, 3)), np.full(1, -1.0), np.full(P, NO_LIMIT), np.zeros((P, 5)),
            1, fp, ip, basis, np.zeros(S, np.int32), np.zeros((1, 3)), np.zeros(1, np.int32),
            np.ones((2, 2)), np.zeros((2, 2, 2)), np.zeros((1, 1, 3)), np.zeros((P, K)), serial)



def warm_up(serial: bool = True) -> float:
    """Compile (or load from the offline cache) the kernel's serial form (``serial=False``:
    its parallel form) now, on a tiny problem; Taichi must be initialised. Returns the
    seconds it took."""
    import os
    import time

    t0 = time.perf_counter()
    population_cost_kernel()(*_dummy_args(serial))
    try:
        os.makedirs(cache_dir(), exist_ok=True)
        with open(_marker(_arch()), "w") as fh:
            fh.write("compiled\n")
    except OSError:  # a read-only cache folder: nothing to remember
        pass
    return time.perf_counter() - t0


def _arch() -> str:
    from engine.backend import current_arch

    return current_arch()


def compile_in_background(arch: str = "cpu"):
    """Start a process that compiles the kernel into the offline cache (Taichi holds the
    interpreter lock while compiling, so a thread would not overlap with this one's
    work); None where it is cached already. The caller waits for it (``.wait()``) before
    its own first use, which then loads from the cache."""
    import os
    import subprocess
    import sys

    if is_cached(arch):
        return None
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        return subprocess.Popen([sys.executable, "-m", "engine.kernel", arch], cwd=root,
                                env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    except OSError:
        return None


if __name__ == "__main__":  # python -m engine.kernel [arch]: fill the offline cache
    import sys

    from engine.backend import init_taichi

    init_taichi(sys.argv[1] if len(sys.argv) > 1 else "cpu")
    warm_up()
    import taichi as ti

    ti.reset()  # writes the offline cache
