"""The closed loop (sim/): truth vs forecast, tracking, guidance, kinematic limits,
collisions judged in the true world, replanning that beats the open loop, and trials that
their seed alone reproduces."""

import copy
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from engine.current import CurrentField
from engine.obstacles import build_tracks
from engine.scenario import ScenarioError, read_scenario_file
from sim.config import ClosedLoopConfig, Uncertainty, parse_closed_loop, split_scenario
from sim.guidance import Guide
from sim.mission import Mission, MissionSpec
from sim.sensor import Tracker
from sim.trial import TrueMovers, current_lookup, run_trial
from sim.truth import correlated_field, draw_truth, true_current

DATA = Path(__file__).parent / "data" / "scenarios"
SMALL = DATA / "closed_loop_small.json"
ZERO = {"current_noise": 0.0, "current_bias_sigma_mps": 0.0, "radius_sigma_scale": 0.0,
        "velocity_sigma_mps": 0.0, "growth_sigma": 0.0}


def small_spec(**sections) -> MissionSpec:
    data, base = read_scenario_file(SMALL)
    data = copy.deepcopy(data)
    for k, v in sections.items():
        data[k] = v
    return MissionSpec(data, str(base), SMALL.name)


@pytest.fixture(scope="module")
def mission(taichi_arch):
    return Mission(small_spec())


# --- configuration -------------------------------------------------------------------
def test_defaults_and_split():
    data, _ = read_scenario_file(SMALL)
    plan, closed = split_scenario(data)
    assert "uncertainty" not in plan and "sensor" in closed and "chart" in plan
    cfg = parse_closed_loop({})
    assert cfg == ClosedLoopConfig()
    assert cfg.replan.every_s == 60.0 and cfg.replan.on_deviation_m == 25.0
    assert cfg.sensor.range_m == 300.0
    assert parse_closed_loop({"replan": False}).replan.enabled is False


@pytest.mark.parametrize("sections, needle", [
    ({"sensor": {"range_m": -3}}, "sensor.range_m must be a non-negative number, got -3"),
    ({"replan": {"every_s": 0}}, "replan.every_s must be a positive number"),
    ({"replan": {"population": 3}}, "replan.population must be an integer >= 4"),
    ({"uncertainty": {"current_bias_mps": [1]}}, "uncertainty.current_bias_mps must be a list"),
    ({"uncertainty": {"velocity_sigma": 0.1}}, "uncertainty.velocity_sigma is not a known key"),
    ({"simulation": "fast"}, "simulation must be an object"),
])
def test_bad_sections_name_the_field(sections, needle):
    with pytest.raises(ScenarioError) as exc:
        parse_closed_loop(sections, "x.json")
    msg = str(exc.value)
    assert msg.startswith("x.json: ") and needle in msg and "\n" not in msg


# --- the truth -----------------------------------------------------------------------
def test_correlated_field_statistics():
    """Unit variance and correlation exp(-r^2 / (2 l^2)) at r = l (= 0.61), estimated
    over many independent fields (an independent check of the smoothing's scaling)."""
    rng = np.random.default_rng(1)
    ell = 400.0
    xs = np.arange(0.0, 2001.0, 100.0)
    f = correlated_field(rng, xs, xs, ell, n_fields=300)
    assert abs(f.mean()) < 0.05
    assert 0.9 < f.std() < 1.05  # bilinear interpolation may lose a few per cent
    a = f[:, 5:15, 5:15].ravel()
    b = f[:, 9:19, 5:15].ravel()  # shifted by 4 nodes = 400 m = l
    rho = np.corrcoef(a, b)[0, 1]
    assert abs(rho - math.exp(-0.5)) < 0.06
    c = f[:, 17:20, 5:15].ravel()  # 1200 m = 3 l from a's first rows
    assert abs(np.corrcoef(f[:, 5:8, 5:15].ravel(), c)[0, 1]) < 0.08


def test_true_current_is_forecast_without_uncertainty_and_biased_with_it(mission):
    fc = mission.world.current
    cur, bias = true_current(fc, Uncertainty(**ZERO), np.random.default_rng(0))
    assert np.array_equal(bias, [0.0, 0.0])
    assert np.array_equal(cur.u_north, fc.u_north) and np.array_equal(cur.v_east, fc.v_east)
    unc = Uncertainty(current_noise=0.0, current_bias_mps=(0.1, -0.2),
                      current_bias_sigma_mps=0.0)
    cur, bias = true_current(fc, unc, np.random.default_rng(0))
    assert np.allclose(cur.u_north - fc.u_north, 0.1) and np.allclose(cur.v_east - fc.v_east, -0.2)
    # multiplicative noise: zero where the forecast is zero
    still = CurrentField.zeros(mission.world.grid)
    cur, _ = true_current(still, Uncertainty(current_bias_sigma_mps=0.0), np.random.default_rng(3))
    assert np.all(cur.u_north == 0.0)


def test_truth_draws_are_seeded_and_perturb_what_the_issue_says(mission):
    m = mission
    args = (m.world.current, m.static, m.moving)
    a = draw_truth(*args, m.config.uncertainty, np.random.default_rng(7), 0.05)
    b = draw_truth(*args, m.config.uncertainty, np.random.default_rng(7), 0.05)
    c = draw_truth(*args, m.config.uncertainty, np.random.default_rng(8), 0.05)
    assert np.array_equal(a.current.u_north, b.current.u_north)
    assert np.array_equal(a.moving_vel, b.moving_vel)
    assert not np.array_equal(a.moving_vel, c.moving_vel)
    # static radius ~ N(R, sigma), moving velocity ~ v + N(0, 0.3^2) (the scenario's)
    radii = [draw_truth(*args, m.config.uncertainty, np.random.default_rng(s), 0.05)
             .static_radius[0] for s in range(400)]
    assert abs(np.mean(radii) - 25.0) < 1.0 and abs(np.std(radii) - 5.0) < 0.7
    vel = np.array([draw_truth(*args, m.config.uncertainty, np.random.default_rng(s), 0.05)
                    .moving_vel[0] for s in range(400)])
    assert np.allclose(vel.mean(0), [-0.6, 0.0], atol=0.05)
    assert np.allclose(vel.std(0), 0.3, atol=0.04)
    z = draw_truth(*args, Uncertainty(**ZERO), np.random.default_rng(7), 0.05)
    assert z.static_radius[0] == 25.0 and np.array_equal(z.moving_vel[0], [-0.6, 0.0])


def test_true_movers_follow_the_models_ode(mission):
    """With no uncertainty the simulator's obstacle motion is the model's table
    (engine.obstacles.build_tracks, Heun at the same step)."""
    m = mission
    moving = [replace(m.moving[0], drifts_with_current=True, growth=None)]
    truth = draw_truth(m.world.current, [], moving, Uncertainty(**ZERO),
                       np.random.default_rng(0), 0.05)
    movers = TrueMovers(truth, current_lookup(truth.current))
    dt = 0.5
    tab = build_tracks([], moving, m.world.current, 100.0, dt_s=dt, growth_per_current=0.05)
    for k in range(1, 201):
        movers.step(dt)
        assert movers.x[0] == pytest.approx(tab.center[0, k, 0], abs=1e-9)
        assert movers.y[0] == pytest.approx(tab.center[0, k, 1], abs=1e-9)
        assert movers.r[0] == pytest.approx(tab.radius[0, k], abs=1e-9)


# --- tracking ------------------------------------------------------------------------
def test_tracker_converges_and_predicts_with_growing_uncertainty():
    from sim.config import Sensor

    sen = Sensor(position_sigma_m=3.0, radius_sigma_m=2.0, accel_sigma_mps2=0.001)
    tr = Tracker(2, [True, False], prior_velocity_var=0.3 ** 2, sensor=sen)
    rng = np.random.default_rng(0)
    v_true = np.array([0.4, -0.7])
    for k in range(60):
        t = 2.0 * k
        nz = rng.standard_normal((2, 3))
        tr.observe(0, t, 100 + 3 * nz[0, 0], 200 + 3 * nz[0, 1], 30 + 2 * nz[0, 2], (0, 0), 0.0)
        p = np.array([500.0, 600.0]) + v_true * t
        tr.observe(1, t, p[0] + 3 * nz[1, 0], p[1] + 3 * nz[1, 1], 40 + 2 * nz[1, 2],
                   (0.0, 0.0), 0.0)
    c, v, r, sp = tr.estimate(0, 118.0)
    assert np.allclose(c, [100, 200], atol=2.0) and abs(r - 30) < 1.5 and np.all(v == 0)
    c, v, r, sp = tr.estimate(1, 118.0)
    assert np.allclose(v, v_true, atol=0.05) and np.allclose(c, [500, 600] + v_true * 118, atol=3)
    tau = np.array([0.0, 100.0, 400.0])
    cen, rad = tr.table(1, 118.0, tau, k_sigma=2.0)
    assert np.allclose(cen[2], c + v * 400.0)
    assert rad[0] > 40 - 2 and rad[0] < rad[1] < rad[2]  # uncertainty grows the radius
    assert tr.seen == [True, True] and tr.n_obs_seen == [60, 60]


# --- guidance ------------------------------------------------------------------------
def test_guide_cross_track_sign_and_end():
    g = Guide(np.array([[0.0, 0.0, 5.0], [0.0, 100.0, 5.0], [0.0, 200.0, 15.0]]))
    e, chi, z_ahead, beyond = g.project(3.0, 50.0, 20.0)  # x north: port of an eastward path
    assert e == pytest.approx(-3.0) and chi == pytest.approx(math.pi / 2) and not beyond
    e, chi, z_ahead, beyond = g.project(-4.0, 150.0, 20.0)  # south: starboard
    assert e == pytest.approx(4.0) and z_ahead == pytest.approx(5.0 + 10.0 * 70 / 100)
    e, chi, z_ahead, beyond = g.project(0.0, 230.0, 20.0)
    assert beyond and z_ahead == 15.0


# --- flying --------------------------------------------------------------------------
def test_kinematic_limits_hold_at_every_step(taichi_arch):
    m = Mission(small_spec(simulation={"record_every_s": 0.5}))
    veh = m.world.vehicle
    for res in run_trial(m, 3):
        tr = res.trajectory
        dpsi = np.abs((np.diff(tr[:, 4]) + np.pi) % (2 * np.pi) - np.pi)
        dt = np.diff(tr[:, 0])
        ok = dt > 0
        assert np.all(dpsi[ok] / dt[ok] <= veh.yaw_rate_max_rad_s + 1e-9)
        assert np.all(np.abs(tr[:, 5]) <= veh.pitch_max_rad + 1e-12)
        assert np.all((tr[:, 3] >= veh.depth_min_m) & (tr[:, 3] <= veh.depth_max_m))
        pitch_rate = np.abs(np.diff(tr[:, 5]))[ok] / dt[ok]
        assert np.all(pitch_rate <= math.radians(m.config.simulation.pitch_rate_max_deg_s) + 1e-9)


def test_open_loop_without_uncertainty_flies_the_plan(taichi_arch):
    """Truth = forecast: the vehicle tracks the mission plan within a metre and arrives
    at about the planned time (the guidance, not the planner, is what is tested)."""
    m = Mission(small_spec(uncertainty=ZERO, replan=False))
    (res,) = run_trial(m, 0, modes=("open",))
    assert res.success and res.replans == 0
    assert res.max_cross_track_m < 1.0
    assert abs(res.travel_time_s - m.plan.time_s) < 0.03 * m.plan.time_s
    g = m.plan.xyz
    d = np.min(np.hypot(res.trajectory[:, 1:2] - g[None, :, 0], res.trajectory[:, 2:3] - g[None, :, 1]), axis=1)
    assert d.max() < 1.5


def _ambush(mission):
    """A truth in which the moving obstacle's velocity puts it on the mission plan when
    the vehicle passes its track (no other uncertainty)."""
    m = mission
    plan = m.plan
    ob = m.moving[0]
    k = int(np.argmin(np.abs(plan.xyz[:, 1] - ob.y)))
    t_star, x_star = float(plan.t[k]), float(plan.xyz[k, 0])
    truth = draw_truth(m.world.current, m.static, m.moving, Uncertainty(**ZERO),
                       np.random.default_rng(0), m.scenario.growth_per_current)
    vel = np.array([[(x_star - ob.x) / t_star, 0.0]])
    return replace(truth, moving_vel=vel)


def test_replanning_avoids_what_the_open_loop_hits(mission):
    truth = _ambush(mission)
    closed, opened = run_trial(mission, 11, truth=truth)
    assert opened.mode == "open" and opened.collided and opened.contact == "obstacle"
    assert opened.contact_obstacle == len(mission.static)  # the moving one
    assert opened.min_obstacle_clearance_m < 0 and not opened.arrived
    assert closed.mode == "closed" and closed.success and closed.min_obstacle_clearance_m > 0
    assert closed.replans >= 1 and closed.triggers["obstacle"] >= 1
    assert len(closed.replan_latencies_ms) == closed.replans - closed.replan_failures
    assert all(v > 0 for v in closed.replan_latencies_ms)


def test_contact_is_judged_against_the_true_radius(mission):
    """A static obstacle whose true radius swallows the route is a contact, open loop;
    the same obstacle within its forecast radius is not."""
    truth = _ambush(mission)
    truth = replace(truth, moving_vel=np.array([[0.0, 0.0]]),
                    moving_xy0=np.array([[5000.0, 5000.0]]))  # the mover out of the way
    (clear,) = run_trial(mission, 0, truth=truth, modes=("open",))
    assert clear.success
    j_near = 0
    d = np.hypot(mission.plan.xyz[:, 0] - truth.static_xy[0, 0],
                 mission.plan.xyz[:, 1] - truth.static_xy[0, 1]).min()
    big = replace(truth, static_radius=np.array([d + 5.0]))
    (hit,) = run_trial(mission, 0, truth=big, modes=("open",))
    assert hit.collided and hit.contact == "obstacle" and hit.contact_obstacle == j_near
    assert hit.min_obstacle_clearance_m < 0
    assert clear.min_obstacle_clearance_m == pytest.approx(
        d - truth.static_radius[0], abs=2.0)  # judged at the 0.5 s steps (1.5 m apart)


def test_a_seed_alone_reproduces_a_trial(mission, taichi_arch):
    a = run_trial(mission, 5, trial=5)
    run_trial(mission, 9)  # other trials in between change nothing
    b = run_trial(mission, 5, trial=5)
    other = Mission(small_spec())  # a fresh mission (another worker) too
    c = run_trial(other, 5, trial=5)
    for x, y, z in zip(a, b, c):
        assert np.array_equal(x.trajectory, y.trajectory)
        assert np.array_equal(x.trajectory, z.trajectory)
        assert x.row()["replans"] == z.row()["replans"]
    d = run_trial(mission, 6, trial=6)
    assert not np.array_equal(a[0].trajectory[:, 1:3][:50], d[0].trajectory[:, 1:3][:50])


def test_replan_with_refinement_returns_a_checked_path(mission):
    """replan.refine: the CasADi refinement on the replanned path (built per call); the
    path it returns is judged at 2 m in the believed world."""
    m = mission
    c, r = m.planner.prior_tables(30.0)
    start = m.plan.xyz[40]
    plain = m.planner.replan(start, c, r, m.plan.xyz[41:], seed=1, population=16,
                             iterations=30, spread_m=30.0)
    refined = m.planner.replan(start, c, r, m.plan.xyz[41:], seed=1, population=16,
                               iterations=30, spread_m=30.0, refine=True)
    assert np.allclose(refined.xyz[0], start) and np.allclose(refined.xyz[-1], m.goal)
    if refined.t.size:  # refined: timed by the evaluator at 2 m, no faster than DE's
        assert refined.feasible and refined.time_s <= 1.005 * plain.time_s
        assert np.max(np.linalg.norm(np.diff(refined.xyz, axis=0), axis=1)) <= 2.0 + 1e-9
    else:  # the refinement kept DE's path
        assert np.array_equal(refined.ctrl, plain.ctrl)
