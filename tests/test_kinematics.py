"""Exact crabbing kinematics: ground speed, body velocities, angles."""

import numpy as np
import pytest

from engine.kinematics import (body_velocities, ground_speed, rotation_nb, track_angles,
                               track_directions, wrap_angle)


def test_no_current_ground_speed_is_V():
    e = np.array([[1.0, 0, 0], [0, 1.0, 0], [0.6, 0.0, 0.8]])
    s, ok = ground_speed(e, np.zeros((3, 2)), 3.0)
    assert np.allclose(s, 3.0) and ok.all()


def test_along_against_and_across():
    V, c = 3.0, 1.0
    e = np.array([1.0, 0.0, 0.0])
    assert ground_speed(e, [c, 0.0], V)[0] == pytest.approx(V + c)
    assert ground_speed(e, [-c, 0.0], V)[0] == pytest.approx(V - c)
    assert ground_speed(e, [0.0, c], V)[0] == pytest.approx(np.sqrt(V**2 - c**2))


def test_ground_speed_solves_the_vector_equation():
    rng = np.random.default_rng(0)
    e = rng.normal(size=(200, 3))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    c = rng.uniform(-1.4, 1.4, (200, 2))  # |c| < V = 2
    s, ok = ground_speed(e, c, 2.0)
    assert ok.all()
    water = s[:, None] * e - np.column_stack([c, np.zeros(200)])
    assert np.allclose(np.linalg.norm(water, axis=1), 2.0)


def test_current_stronger_than_V_across_is_unflyable_not_nan():
    e = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    c = np.array([[0.0, 4.0], [-5.0, 0.0]])  # across, stronger; against, stronger
    s, ok = ground_speed(e, c, 3.0)
    assert not ok.any()
    assert np.all(np.isfinite(s)) and np.allclose(s, 0.3)


def test_track_angles_and_vertical_segment_keeps_heading():
    d = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, -5.0], [0.0, -2.0, 2.0]])
    psi, theta = track_angles(d)
    assert psi[0] == pytest.approx(np.pi / 4) and psi[1] == pytest.approx(np.pi / 4)
    assert psi[2] == pytest.approx(-np.pi / 2)
    assert theta[1] == pytest.approx(np.pi / 2)  # rising: nose up
    assert theta[2] == pytest.approx(-np.pi / 4)  # diving
    psi0, _ = track_angles(np.array([[0.0, 0.0, 1.0], [3.0, 0.0, 0.0]]), psi_prev=0.7)
    assert psi0[0] == pytest.approx(0.7)


def test_rotation_is_eq2_and_body_x_is_track():
    psi, theta = 0.3, -0.2
    R = rotation_nb(psi, theta)
    assert np.allclose(R @ R.T, np.eye(3))
    assert np.allclose(R[:, 0], track_directions(psi, theta))


def test_body_velocities_surge_sway_heave():
    # along +x, current from the east side (pushing west): the vehicle crabs east
    V = 3.0
    e = np.array([[1.0, 0.0, 0.0]])
    c = np.array([[0.0, -1.0]])
    s, _ = ground_speed(e, c, V)
    u, v, w = body_velocities(np.array([0.0]), np.array([0.0]), s, e, c)
    assert u[0] == pytest.approx(np.sqrt(8.0)) and v[0] == pytest.approx(1.0)
    assert w[0] == pytest.approx(0.0) and u[0]**2 + v[0]**2 + w[0]**2 == pytest.approx(V**2)


def test_wrap_angle():
    a = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 0.1, -3.0 * np.pi / 2]))
    assert np.allclose(a, [np.pi, np.pi, np.pi, 0.1, np.pi / 2])
