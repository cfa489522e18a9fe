"""The path the vehicle follows, and where the vehicle is on it (for line-of-sight guidance).

:class:`Guide` holds a plan's path as a polyline (vertices at most ``max_step_m`` apart)
and projects the vehicle onto it: the nearest point on the segments in a window from the
last projection forward (so the projection never jumps to a later pass of a winding
path), the signed cross-track error e (positive to starboard of the path's direction),
the path's course there and its depth ``lookahead`` metres further on. The guidance law
(``sim.trial``) is Fossen's line-of-sight law on the course over ground,
chi_d = chi_path - atan(e / lookahead).
"""

from __future__ import annotations

import math

import numpy as np

WINDOW_BACK = 2
WINDOW_AHEAD = 16


class Guide:
    """A path to follow.

    Args:
        xyz: (M >= 2, 3) the path (NED metres).
        max_step_m: vertices kept at most this far apart (the plan's 2 m samples are
            thinned to about this spacing: the projection then searches fewer segments).
    """

    def __init__(self, xyz, max_step_m: float = 4.0):
        xyz = np.asarray(xyz, float)
        seg = np.linalg.norm(np.diff(xyz[:, :2], axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        # thin: keep a vertex whenever the arc length since the last kept one reaches the
        # step, and the last vertex; drop repeated points
        keep = [0]
        for i in range(1, len(s) - 1):
            if s[i] - s[keep[-1]] >= max_step_m:
                keep.append(i)
        if s[-1] - s[keep[-1]] > 1e-9 or len(keep) == 1:
            keep.append(len(s) - 1)
        p = xyz[keep]
        d = np.diff(p[:, :2], axis=0)
        L = np.linalg.norm(d, axis=1)
        L = np.where(L > 0, L, 1e-12)
        self.px, self.py, self.pz = p[:, 0].tolist(), p[:, 1].tolist(), p[:, 2].tolist()
        self.ux, self.uy = (d[:, 0] / L).tolist(), (d[:, 1] / L).tolist()
        self.L = L.tolist()
        self.s = np.concatenate([[0.0], np.cumsum(L)]).tolist()
        self.chi = np.arctan2(d[:, 1], d[:, 0]).tolist()
        self.n_seg = len(self.L)
        self.k = 0
        self.xyz = p

    @property
    def length_m(self) -> float:
        return self.s[-1]

    def course(self, k: int) -> float:
        """Course (rad, from north towards east) of segment k."""
        return self.chi[min(max(k, 0), self.n_seg - 1)]

    def project(self, x: float, y: float, lookahead: float):
        """(e, chi, z_ahead, beyond): cross-track error (m, + starboard), the path's
        course at the projection, the path's depth ``lookahead`` further along, and
        whether the vehicle is past the path's end."""
        px, py, ux, uy, L = self.px, self.py, self.ux, self.uy, self.L
        lo = max(self.k - WINDOW_BACK, 0)
        hi = min(self.k + WINDOW_AHEAD, self.n_seg - 1)
        best, bi, ba = math.inf, lo, 0.0
        for i in range(lo, hi + 1):
            dx, dy = x - px[i], y - py[i]
            a = dx * ux[i] + dy * uy[i]
            ac = 0.0 if a < 0.0 else (L[i] if a > L[i] else a)
            ex, ey = dx - ac * ux[i], dy - ac * uy[i]
            d2 = ex * ex + ey * ey
            if d2 < best:
                best, bi, ba = d2, i, a
        self.k = bi
        e = -(x - px[bi]) * uy[bi] + (y - py[bi]) * ux[bi]
        beyond = bi == self.n_seg - 1 and ba > L[bi]
        # depth ahead
        target = self.s[bi] + min(max(ba, 0.0), L[bi]) + lookahead
        s = self.s
        m = bi
        while m < self.n_seg and s[m + 1] < target:
            m += 1
        if m >= self.n_seg:
            z_ahead = self.pz[-1]
        else:
            w = (target - s[m]) / L[m]
            w = 0.0 if w < 0.0 else (1.0 if w > 1.0 else w)
            z_ahead = self.pz[m] + w * (self.pz[m + 1] - self.pz[m])
        return e, self.chi[bi], z_ahead, beyond

    def remaining(self) -> np.ndarray:
        """(M, 3) the path from the vertex after the last projection to its end."""
        return self.xyz[min(self.k + 1, self.n_seg):]
