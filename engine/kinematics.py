"""Exact kinematics of a constant-speed vehicle crabbing into a current (docs/model.md).

The vehicle moves at a constant water-referenced speed V and heads into the current so
that its ground track follows the path. Along a unit direction e (3-D) with a horizontal
current c the ground speed s solves |s e - c| = V:

    s = c.e + sqrt(V^2 - |c x e|^2),    |c x e|^2 = |c|^2 - (c.e)^2

All functions are vectorised NumPy over leading axes and never return NaN.
"""

from __future__ import annotations

import numpy as np

UNFLYABLE_SPEED_FRACTION = 0.1
"""Where a segment cannot be flown its ground speed is taken as this fraction of V, so its
time is L / (0.1 V) (docs/model.md) and finite."""


def _as3(c) -> np.ndarray:
    c = np.asarray(c, dtype=float)
    if c.shape[-1] == 2:
        c = np.concatenate([c, np.zeros(c.shape[:-1] + (1,))], axis=-1)
    return c


def ground_speed(e, c, V) -> tuple[np.ndarray, np.ndarray]:
    """Ground speed along unit direction ``e`` in current ``c`` at water speed ``V``.

    Args:
        e: unit directions, shape (..., 3) (NED).
        c: current, shape (..., 2) (u_north, v_east) or (..., 3) with a zero third entry.
        V: water-referenced speed in m/s (> 0), scalar or broadcastable.

    Returns:
        (s, flyable): s (...) the ground speed in m/s; flyable (...) bool, True where
        V^2 - |c x e|^2 >= 0 and s > 0. Where not flyable, s = 0.1 V (never NaN).
    """
    e = np.asarray(e, dtype=float)
    c = _as3(c)
    V = np.asarray(V, dtype=float)
    ce = np.sum(c * e, axis=-1)
    cross2 = np.sum(c * c, axis=-1) - ce * ce
    disc = V * V - cross2
    root = np.sqrt(np.maximum(disc, 0.0))
    s = ce + root
    flyable = (disc >= 0.0) & (s > 0.0)
    s = np.where(flyable, s, UNFLYABLE_SPEED_FRACTION * V)
    return s, flyable


def track_angles(d, psi_prev: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Heading and pitch of segments with displacement ``d`` (..., n, 3) -> (..., n) each.

    psi = atan2(dy, dx); theta = atan2(-dz, hypot(dx, dy)) (positive nose up, i.e.
    rising). A segment with no horizontal extent keeps the previous segment's psi along
    the last-but-one axis (``psi_prev`` for the first). A (3,) displacement is one segment.
    """
    d = np.asarray(d, dtype=float)
    if d.ndim == 1:
        d = d.reshape(1, 3)
    horiz = np.hypot(d[..., 0], d[..., 1])
    psi = np.arctan2(d[..., 1], d[..., 0])
    theta = np.arctan2(-d[..., 2], horiz)
    has = horiz > 0.0
    if not has.all():
        # carry the last defined heading forward (psi_prev before the first one)
        idx = np.where(has, np.arange(psi.shape[-1]), -1)
        idx = np.maximum.accumulate(idx, axis=-1)
        kept = np.take_along_axis(psi, np.maximum(idx, 0), axis=-1)
        psi = np.where(idx >= 0, kept, psi_prev)
    return psi, theta


def track_directions(psi, theta) -> np.ndarray:
    """Unit vector (n, 3) of the body x axis for heading psi and pitch theta (Eq. 2)."""
    psi = np.asarray(psi, dtype=float)
    theta = np.asarray(theta, dtype=float)
    return np.stack([np.cos(psi) * np.cos(theta), np.sin(psi) * np.cos(theta),
                     -np.sin(theta)], axis=-1)


def rotation_nb(psi, theta) -> np.ndarray:
    """Rotation body -> NED of the paper's Eq. 2 (roll 0), shape (..., 3, 3)."""
    psi = np.asarray(psi, dtype=float)
    theta = np.asarray(theta, dtype=float)
    cp, sp, ct, st = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta)
    z = np.zeros_like(cp)
    return np.stack([np.stack([cp * ct, -sp, cp * st], axis=-1),
                     np.stack([sp * ct, cp, sp * st], axis=-1),
                     np.stack([-st, z, ct], axis=-1)], axis=-2)


def body_velocities(psi, theta, s, e, c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surge, sway, heave (u, v, w) in m/s: R(psi, theta)^T (s e - c) (docs/model.md).

    Args:
        psi, theta: (...) heading and pitch in radians (the track frame).
        s: (...) ground speed; e: (..., 3) unit track direction; c: (..., 2|3) current.

    The rows of R^T (:func:`rotation_nb`) written out: the same numbers as the matrix
    product, without building the (..., 3, 3) matrices.
    """
    return body_velocities_cs(np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta),
                              s, e, c)


def body_velocities_cs(cp, sp, ct, st, s, e, c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`body_velocities` from cos/sin of psi (cp, sp) and of theta (ct, st)."""
    c = _as3(c)
    s = np.asarray(s, dtype=float)
    e = np.asarray(e, dtype=float)
    wx, wy, wz = s * e[..., 0] - c[..., 0], s * e[..., 1] - c[..., 1], s * e[..., 2] - c[..., 2]
    u = cp * ct * wx + sp * ct * wy - st * wz
    v = -sp * wx + cp * wy
    w = cp * st * wx + sp * st * wy + ct * wz
    return u, v, w


def wrap_angle(a) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi  # [-pi, pi)
    return np.where(w == -np.pi, np.pi, w)
