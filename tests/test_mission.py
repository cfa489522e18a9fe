"""The pipeline in the library (engine.mission): every stage reported, results as objects,
path.json's content as a plain dict, no files written."""

import json
from pathlib import Path

import numpy as np
import pytest

from engine.mission import MissionResult, Progress, plan_mission
from engine.scenario import parse_scenario

ROOT = Path(__file__).resolve().parent.parent
CHART = ROOT / "maps" / "charts" / "benoits_cove.png"


SCENARIO = {
    "chart": {"image": str(CHART)},
    "start": [2095.0, 305.0, 10.0],
    "goals": [[1500.0, 1200.0, 20.0], [2245.0, 1605.0, 15.0]],
    "current": {"vortices": [{"x": 1200, "y": 900, "strength": 500, "radius": 200}]},
    "obstacles": [{"type": "static", "x": 1800, "y": 800, "radius": 30, "sigma": 5},
                  {"type": "moving", "x": 1700, "y": 1100, "radius": 25,
                   "velocity": [0.1, -0.1]}],
    "planner": {"population": 16, "iterations": 6, "control_points": 4, "seed": 2},
}


@pytest.fixture(scope="module")
def mission_and_events(taichi_arch):
    events = []
    mission = plan_mission(parse_scenario(SCENARIO, ROOT), progress=events.append, workers=1)
    return mission, events


def test_every_stage_is_reported_and_timed(mission_and_events):
    mission, events = mission_and_events
    assert isinstance(mission, MissionResult) and all(isinstance(e, Progress) for e in events)
    finished = [(e.stage, e.goal) for e in events if e.finished]
    assert finished == [("chart", 0), ("world", 0), ("kernel", 0), ("reference", 0),
                        ("de", 1), ("de", 2), ("refine", 1), ("refine", 2), ("evaluate", 0)]
    # every stage starts before it ends, DE reports each generation of each goal
    for stage, goal in finished:
        firsts = [i for i, e in enumerate(events) if (e.stage, e.goal) == (stage, goal)]
        assert not events[firsts[0]].finished and events[firsts[-1]].finished
    gens = [e.done for e in events if e.stage == "de" and e.goal == 1 and not e.finished]
    assert gens[1:] == list(range(7))  # the start event, then generations 0..6
    kernel = next(e for e in events if e.stage == "kernel" and e.finished)
    assert "compiled" in kernel.note or "loaded" in kernel.note
    assert set(mission.timings_s) == {"grid", "world", "kernel", "reference", "de", "refine",
                                      "evaluate"}


def test_results_are_objects_and_the_document_is_plain_json(mission_and_events):
    mission, _ = mission_and_events
    assert [g.index for g in mission.goals] == [1, 2]
    for g in mission.goals:
        assert g.xyz.shape[1] == 3 and g.t.shape == (g.xyz.shape[0],)
        assert np.linalg.norm(np.diff(g.xyz, axis=0), axis=1).max() <= 10.0 + 1e-9
        assert g.source in ("refined", "de") and g.evaluation.feasible
        assert g.travel_time_s == pytest.approx(g.t[-1])
    doc = mission.document(["path.json"])
    text = json.dumps(doc, allow_nan=False)  # plain types, no NaN
    back = json.loads(text)
    assert back["schema_version"] == 1 and back["files"] == ["path.json"]
    assert [g["index"] for g in back["goals"]] == [1, 2]
    assert back["goals"][0]["waypoints"][0]["t"] == 0.0
    # the "de" section: the search's size and how it did against its seeds
    for g, gd in zip(mission.goals, back["goals"]):
        de = gd["de"]
        assert de["n_free_control_points"] == g.plan.ctrl.shape[0] - 2
        assert de["n_samples"] == g.plan.n_samples
        assert de["n_seeds"] == 1 + len(g.reference.stats["alternatives"])
        assert len(de["seed_costs"]) == de["n_seeds"]
        assert de["best_seed_cost"] == min(de["seed_costs"])
        assert de["improvement_s"] == pytest.approx(de["best_seed_cost"] - de["best_cost"])
        assert de["improvement_s"] >= 0.0 and 0 <= de["nearest_seed"] < de["n_seeds"]


def test_grid_document_of_a_chart():
    from engine.documents import grid_document
    from maps.chart import load_chart

    doc = grid_document(load_chart(CHART))
    json.dumps(doc, allow_nan=False)
    assert doc["shape"] == [250, 250] and doc["georeference"]["corners"]["sw"]
    assert doc["classification"]["method"].startswith("k-means")


def test_a_helper_process_gives_the_same_mission(mission_and_events):
    """workers=2 (chart, world and refinement in a helper process) plans the same paths
    as every stage in one process, and reports the same stages."""
    serial, serial_events = mission_and_events
    events = []
    waited = []
    so_far = []
    worlds = []
    two = plan_mission(parse_scenario(SCENARIO, ROOT), progress=events.append, workers=2,
                       while_waiting=lambda: waited.append(1), while_refining=so_far.append,
                       on_world=worlds.append)
    assert waited == [1]
    # on_world: once, with the world the paths were judged in and no goals yet
    assert len(worlds) == 1 and worlds[0].world is two.world and worlds[0].goals == []
    assert worlds[0].scenario is two.scenario
    for a, b in zip(serial.goals, two.goals):
        np.testing.assert_array_equal(a.xyz, b.xyz)
        np.testing.assert_array_equal(a.plan.ctrl, b.plan.ctrl)
        assert a.source == b.source and a.travel_time_s == b.travel_time_s
        # the alternatives' routes (searched in the helper with two goals) are the same
        alts_a, alts_b = (g.reference.stats["alternatives"] for g in (a, b))
        assert len(alts_a) == len(alts_b)
        for p, q in zip(alts_a, alts_b):
            np.testing.assert_array_equal(p, q)
        assert (a.reference.stats["alternative_times_s"]
                == b.reference.stats["alternative_times_s"])
    # while_refining: once, with the mission as DE planned it (DE's paths, its results)
    assert len(so_far) == 1
    (before,) = so_far
    assert [g.index for g in before.goals] == [g.index for g in two.goals]
    for g, final in zip(before.goals, two.goals):
        assert g.source == "de" and g.refine is None and g.de is final.de
        np.testing.assert_array_equal(g.de_xyz, final.de_xyz)
        assert g.travel_time_s == pytest.approx(final.plan.evaluation.time_s, rel=1e-6)
    assert sorted((e.stage, e.goal) for e in events if e.finished) == sorted(
        (e.stage, e.goal) for e in serial_events if e.finished)
    assert set(two.timings_s) == set(serial.timings_s)


def test_bad_input_in_the_helper_is_raised_here(taichi_arch):
    from engine.scenario import ScenarioError

    bad = dict(SCENARIO, current={"uniform": [0.0, 5.0]})  # stronger than the vehicle
    with pytest.raises(ScenarioError, match="current"):
        plan_mission(parse_scenario(bad, ROOT), workers=2)


def test_the_document_takes_final_checks_exports_and_a_manifest(mission_and_events):
    """What the command line adds to path.json goes through the library's builder."""
    mission, _ = mission_and_events

    class Check:
        def __init__(self, ok):
            self.feasible = ok

        def summary(self):
            return {"feasible": self.feasible}

    doc = mission.document(["path.json"], checks={1: Check(True), 2: Check(False)},
                           exports={1: {"mission.plan": {"n": 3}}}, manifest={"path.json": 1})
    assert doc["feasible"] is False and doc["manifest"] == {"path.json": 1}
    assert [g["feasible"] for g in doc["goals"]] == [True, False]
    assert doc["goals"][0]["final_check"] == {"feasible": True}
    assert doc["goals"][0]["exports"] == {"mission.plan": {"n": 3}} and doc["goals"][1]["exports"] == {}
    plain = mission.document()
    assert "feasible" not in plain and plain["goals"][0]["final_check"] is None


def test_one_goal_alternatives_with_a_helper_are_the_serial_ones(mission_and_events):
    """With one goal and a helper process the reference and its alternatives are those
    of one process."""
    one = json.loads((ROOT / "tools" / "default_scenario.json").read_text())
    one["goals"] = one["goals"][:1]  # the default run's goal 1: two alternatives
    one["planner"].update(population=16, iterations=2)
    refs = []
    for workers in (1, 2):
        m = plan_mission(parse_scenario(one, ROOT / "tools"), refine=False, workers=workers)
        refs.append(m.goals[0].reference)
    a, b = refs
    np.testing.assert_array_equal(a.xyz, b.xyz)
    assert a.time_s == b.time_s and a.stats["route_key"] == b.stats["route_key"]
    assert len(a.stats["alternatives"]) == len(b.stats["alternatives"]) >= 1
    for p, q in zip(a.stats["alternatives"], b.stats["alternatives"]):
        np.testing.assert_array_equal(p, q)
    assert a.stats["alternative_times_s"] == b.stats["alternative_times_s"]


def test_large_arrays_come_through_shared_memory_value_for_value():
    import multiprocessing as mp
    import os

    from engine.mission import _receive_shared, _send_shared

    if not hasattr(os, "memfd_create"):
        pytest.skip("no memfd on this system")
    here, there = mp.get_context("fork").Pipe()
    big_ro = np.arange(300_000, dtype=float) * 0.1
    big_ro.setflags(write=False)
    big_rw = (np.arange(2_000_000) % 7 == 0).reshape(1000, 2000)
    strided = np.arange(4000.0)[::2]  # not contiguous: in the pickle itself (which must fit
    # the socket's buffer here, with nobody reading while it is sent)
    payload = ({"a": big_ro, "small": np.ones(3)}, big_rw, strided, "text")
    try:
        _send_shared(there, "world", *payload)
        kind, *rest = here.recv()
        assert kind == "shared"
        kind, got_d, got_rw, got_strided, text = _receive_shared(here, *rest)
        assert kind == "world" and text == "text"
        assert got_d["a"].tobytes() == big_ro.tobytes() and not got_d["a"].flags.writeable
        assert np.array_equal(got_d["small"], np.ones(3))
        assert got_rw.dtype == bool and np.array_equal(got_rw, big_rw)
        assert got_rw.flags.writeable and got_rw.ctypes.data % 64 == 0
        got_rw[0, 0] = not got_rw[0, 0]  # this process's copy alone
        assert got_rw[0, 0] != big_rw[0, 0]
        assert np.array_equal(got_strided, strided)
        # nothing large: a plain message
        _send_shared(there, "world", np.ones(5), 3)
        kind, small, n = here.recv()
        assert kind == "world" and n == 3 and np.array_equal(small, np.ones(5))
    finally:
        here.close()
        there.close()


def test_a_message_sent_behind_does_not_wait_for_the_reader():
    """_send_shared(behind=True): a message ten times a socket's buffer returns before
    anything is read (the helper works on while the main process still starts Taichi);
    what arrives is the same, and a later message follows it, in order."""
    import multiprocessing as mp
    import os

    from engine.mission import _receive_shared, _send_shared

    here, there = mp.get_context("fork").Pipe()
    many = [np.arange(12_500, dtype=float) + k for k in range(200)]  # 20 MB, each < 1 MB
    try:
        behind = _send_shared(there, "world", many, "text", behind=True)
        assert behind is not None and behind.busy()  # nobody reads yet
        kind, got, text = here.recv()
        behind.join()
        assert not behind.busy() and kind == "world" and text == "text"
        assert all(np.array_equal(a, b) for a, b in zip(got, many)) and len(got) == 200
        there.send(("next", 1))
        assert here.recv() == ("next", 1)
        if hasattr(os, "memfd_create"):  # the large arrays' way too
            big = np.arange(400_000, dtype=float)
            behind = _send_shared(there, "world", big, many[:3], behind=True)
            kind, *rest = here.recv()
            behind.join()
            assert kind == "shared"
            kind, got_big, got_few = _receive_shared(here, *rest)
            assert kind == "world" and got_big.tobytes() == big.tobytes()
            assert all(np.array_equal(a, b) for a, b in zip(got_few, many[:3]))
        # a reader that has gone: the writer's error is raised by join()
        behind = _send_shared(there, "world", many, behind=True)
        here.close()
        with pytest.raises(OSError):
            behind.join()
    finally:
        here.close()
        there.close()


def test_a_first_runs_helper_sends_the_world_then_the_references(taichi_arch):
    """The helper of a first run (reference=True) searches the references while its world
    is still unread; the main process gets the world, then the references of one process,
    and every progress event (the reference stage's start among them) in order."""
    from engine.mission import _Helper, _references, _Stages, _world
    from engine.scenario import scenario_grid

    scenario = parse_scenario(SCENARIO, ROOT)
    events, timings = [], {}
    stages = _Stages(timings, events.append)
    helper = _Helper.start(scenario, None, refine=False, reference=True)
    try:
        import time

        time.sleep(3.0)  # the helper is ahead of this process, as on a first run
        grid, resolved, world = helper.world(stages)
        (refs,) = helper.references(stages)
    finally:
        helper.close()
    assert [(e.stage, e.finished) for e in events] == [
        ("chart", False), ("chart", True), ("world", False), ("world", True),
        ("reference", False), ("reference", True)]
    assert set(timings) == {"grid", "world", "reference"}
    g = scenario_grid(scenario)
    res, w = _world(scenario, g)
    start = np.asarray(res.scenario.start, float)
    serial = _references(w, start, [np.asarray(p, float) for p in res.scenario.goals])
    assert len(refs) == len(serial) == 2
    for a, b in zip(refs, serial):
        np.testing.assert_array_equal(a.xyz, b.xyz)
        assert a.time_s == b.time_s
        assert len(a.stats["alternatives"]) == len(b.stats["alternatives"])
        for p, q in zip(a.stats["alternatives"], b.stats["alternatives"]):
            np.testing.assert_array_equal(p, q)


def test_a_helper_whose_world_is_never_read_is_closed_at_once():
    """The main process failing before it reads the world: closing its helper does not
    wait for the helper's blocked write (the 5 s join timeout, then a kill)."""
    import time

    from engine.mission import _Helper

    scenario = parse_scenario(SCENARIO, ROOT)
    helper = _Helper.start(scenario, None, refine=True, reference=False)
    time.sleep(2.0)  # the world is built and being written; nobody reads it
    t0 = time.perf_counter()
    helper.close()
    assert time.perf_counter() - t0 < 3.0
    assert not helper.process.is_alive()
