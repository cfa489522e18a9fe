"""The alternatives' fine routes computed ahead (in another process) give the same routes.

``plan_alternatives(ahead=...)`` hands the coarse searches to an ``AlternativeSearch``
of another planner (``alternative_search(coarse=...)``), whose ``speculate`` computes
candidates' fine routes before the main route is known; ``finish`` takes what it is
given and computes the rest. Here the other process is a second planner of a pickled
copy of the world, and every record crosses a pickle, as through the helper's pipe. The
routes must be array-equal to the serial ones whoever computed which candidate.
"""

import pickle

import numpy as np
import pytest

from engine.current import CurrentField, LambVortex
from engine.obstacles import ObstacleTracks
from engine.reference import AlternativeSearch, ReferencePlanner
from engine.world import Vehicle, World
from maps.grid import OccupancyGrid
from test_ocean_plan import _tidal_world as _ocean_tidal_world

START, GOAL = [480.0, 60.0, 10.0], [520.0, 1340.0, 10.0]


def _copy(obj):
    return pickle.loads(pickle.dumps(obj))


def _islands_world(current=True):
    """Five islands across the route (many classes), in a vortex."""
    free = np.ones((100, 140), bool)
    for i0, j0 in ((30, 20), (50, 40), (30, 60), (50, 80), (30, 100)):
        free[i0:i0 + 12, j0:j0 + 12] = False
    grid = OccupancyGrid(free, 10.0)
    cf = (CurrentField.from_vortices([LambVortex(500.0, 700.0, 2500.0, 150.0)], grid)
          if current else CurrentField.zeros(grid))
    return World(grid, cf, ObstacleTracks.empty(), Vehicle())


def _tidal_world():
    """test_ocean_plan's tide (a spatially uniform current turning with a 3 h tide,
    records every 300 s) around an island: the reference search is time-dependent."""
    free = np.ones((60, 70), bool)
    free[20:40, 25:35] = False
    return _ocean_tidal_world(free)


class _Channel:
    """``speculate``'s channel, in one process: ``update(block=True)`` means nothing
    more will come (the other process has finished)."""

    def __init__(self, main=None, taken=()):
        self.main, self.taken = main, set(taken)
        self.stopped = False
        self.started_log, self.records = [], {}

    def update(self, block):
        if block:
            self.stopped = True

    def started(self, i):
        self.started_log.append(i)

    def done(self, i, record):
        self.records[i] = _copy(record)


class _Ahead:
    """``plan_alternatives``' ahead: on the coarse searches, a second planner (of a copy
    of the world) speculates with ``channel``; ``fetch`` hands over what it computed
    (``only``: just those candidates), ``classes`` the candidates it listed."""

    def __init__(self, world, channel, only=None, k=4):
        self.world, self.channel, self.only, self.k = _copy(world), channel, only, k
        self.fetched, self.main = [], None

    def coarse(self, portable):
        other = ReferencePlanner(self.world).alternative_search(
            START, GOAL, self.k, coarse=_copy(portable))
        self.classes = _copy(other.classes)
        self.islands = _copy(other.rp._islands)
        other.speculate(self.channel)

    def listed(self):
        return (self.classes, self.islands) if hasattr(self, "classes") else None

    def main_route(self, waypoints):
        self.main = np.array(waypoints)

    def fetch(self, search, i):
        self.fetched.append(i)
        if i in self.channel.records and (self.only is None or i in self.only):
            search.provide(i, self.channel.records[i])


def _assert_same(a, b):
    assert len(a) == len(b)
    for p, q in zip(a, b):
        np.testing.assert_array_equal(p.xyz, q.xyz)
        np.testing.assert_array_equal(p.waypoints, q.waypoints)
        assert p.time_s == q.time_s and p.length_m == q.length_m
        assert p.stats["route_key"] == q.stats["route_key"]
        assert p.graph_time_s == q.graph_time_s and p.n_nodes == q.n_nodes
        assert p.evaluation.max_violation == q.evaluation.max_violation


def _computed_here(monkeypatch):
    """Candidates whose fine route this process computes (the counts of
    ``_alternative_route`` calls)."""
    calls = []
    orig = ReferencePlanner._alternative_route

    def counted(self, *args):
        calls.append(self)
        return orig(self, *args)

    monkeypatch.setattr(ReferencePlanner, "_alternative_route", counted)
    return calls


@pytest.fixture(scope="module")
def islands():
    w = _islands_world()
    serial = ReferencePlanner(w).plan_alternatives(START, GOAL, k=4)
    assert len(serial) == 3  # the world has classes to choose from
    return w, serial


def test_speculated_before_the_main_route_gives_the_serial_routes(islands, monkeypatch):
    w, serial = islands
    channel = _Channel()
    ahead = _Ahead(w, channel)
    rp = ReferencePlanner(w)
    calls = _computed_here(monkeypatch)
    got = rp.plan_alternatives(START, GOAL, k=4, ahead=ahead)
    _assert_same(got, serial)
    assert channel.started_log and set(channel.records) == set(channel.started_log)
    # what was speculated was not computed again here
    here = [c for c in calls if c is rp]
    assert len(here) == len(set(ahead.fetched) - set(channel.records))
    # the other planner's classes are the main planner's (the same coarse searches)
    assert ahead.classes == AlternativeSearch(rp, np.array(START), np.array(GOAL), 4,
                                              max_stretch=1.5, max_shared=0.8).classes


@pytest.mark.parametrize("only", [(), (0,), (1, 2), (3, 5, 7)])
def test_any_part_handed_over_gives_the_serial_routes(islands, only):
    w, serial = islands
    ahead = _Ahead(w, _Channel(), only=set(only))
    _assert_same(ReferencePlanner(w).plan_alternatives(START, GOAL, k=4, ahead=ahead), serial)


def test_speculated_with_the_main_route_is_exactly_what_finish_needs(islands, monkeypatch):
    w, serial = islands
    rp = ReferencePlanner(w)
    probe = _Ahead(w, _Channel(), only=set())  # the serial run: which candidates it needs
    rp.plan_alternatives(START, GOAL, k=4, ahead=probe)
    needed = probe.fetched
    channel = _Channel(main=probe.main)
    other = ReferencePlanner(_copy(w)).alternative_search(START, GOAL, 4)
    other.speculate(channel)
    assert channel.started_log == needed  # in order, nothing more
    calls = _computed_here(monkeypatch)
    ahead = _Ahead(w, channel)
    ahead.coarse = None  # already speculated
    rp2 = ReferencePlanner(w)
    _assert_same(rp2.plan_alternatives(START, GOAL, k=4, ahead=ahead), serial)
    assert not [c for c in calls if c is rp2]
    # a candidate the other process has taken is not computed here; the guess goes on
    # past it (as if it were kept, as its coarse route), with the selection's own bound
    taken = _Channel(main=probe.main, taken={needed[1]})
    ReferencePlanner(_copy(w)).alternative_search(START, GOAL, 4).speculate(taken)
    assert taken.started_log[0] == needed[0] and needed[1] not in taken.started_log
    assert set(needed[2:]) <= set(taken.started_log) and len(taken.started_log) <= 3 * 4


def test_speculation_stops_when_told():
    channel = _Channel()
    channel.stopped = True
    ReferencePlanner(_islands_world()).alternative_search(START, GOAL, 4).speculate(channel)
    assert channel.started_log == []


def test_in_a_time_varying_forecast_too():
    w = _tidal_world()
    start, goal = [60.0, 60.0, 5.0], [1150.0, 1300.0, 5.0]
    serial = ReferencePlanner(w).plan_alternatives(start, goal, k=3)
    assert serial[0].stats["time_dependent"]["records"] > 1 and len(serial) >= 2
    channel = _Channel()
    other = ReferencePlanner(_copy(w)).alternative_search(start, goal, 3)
    other.speculate(channel)
    assert channel.records

    class Ahead:
        def fetch(self, search, i):
            if i in channel.records:
                search.provide(i, channel.records[i])

        def main_route(self, waypoints):
            pass

    _assert_same(ReferencePlanner(w).plan_alternatives(start, goal, k=3, ahead=Ahead()),
                 serial)


# --- the main process's side of the helper (engine.mission._HelperAhead) ----------------
class _FakeHelper:
    """The helper as ``_HelperAhead`` sees it: ``conn`` (``send`` recorded, or broken;
    ``poll``) and ``_next``, which hands out ``messages`` in order."""

    def __init__(self, messages=(), broken=False):
        helper = self
        self.messages, self.sent, self.broken = list(messages), [], broken

        class Conn:
            def send(self, message):
                if helper.broken:
                    raise BrokenPipeError(32, "Broken pipe")
                helper.sent.append(message)

            def poll(self):
                return bool(helper.messages)

        self.conn = Conn()

    def _next(self, stages):
        kind, *payload = self.messages.pop(0)
        return kind, payload


def _mission_refs(w, ahead):
    from engine.mission import _references

    (ref,) = _references(w, np.array(START), [np.array(GOAL)], ahead=ahead)
    return ref


def _same_refs(a, b):
    np.testing.assert_array_equal(a.xyz, b.xyz)
    assert len(a.stats["alternatives"]) == len(b.stats["alternatives"])
    for p, q in zip(a.stats["alternatives"], b.stats["alternatives"]):
        np.testing.assert_array_equal(p, q)
    assert a.stats["alternative_times_s"] == b.stats["alternative_times_s"]


def test_a_helper_that_has_gone_or_failed_leaves_the_routes_to_this_process(islands):
    from engine.mission import _HelperAhead, _references

    w, _ = islands
    (serial,) = _references(w, np.array(START), [np.array(GOAL)])
    gone = _HelperAhead(_FakeHelper(broken=True), None)
    _same_refs(_mission_refs(w, gone), serial)
    assert gone.failed
    failed = _HelperAhead(_FakeHelper([("alt_start", 1), ("alt_failed",)]), None)
    _same_refs(_mission_refs(w, failed), serial)
    assert failed.failed


def test_what_the_helper_sends_is_taken_and_the_rest_computed_here(islands):
    from engine.mission import _HelperAhead, _references

    w, _ = islands
    (serial,) = _references(w, np.array(START), [np.array(GOAL)])
    other = ReferencePlanner(_copy(w)).alternative_search(START, GOAL, 4)
    records = {i: _copy(other.portable(i)) for i in (1, 2)}
    fake = _FakeHelper([("alt_classes", _copy(other.classes), _copy(other.rp._islands)),
                        ("alt_start", 1), ("alt", 1, records[1]),
                        ("alt_start", 2), ("alt", 2, records[2])])
    ahead = _HelperAhead(fake, None)
    _same_refs(_mission_refs(w, ahead), serial)
    ahead.close()  # as mission._plan does after the reference stage
    kinds = [m[0] for m in fake.sent]
    assert kinds[:2] == ["coarse", "main_route"] and kinds[-1] == "alternatives_done"
    # candidates 1 and 2 came from the helper; the others needed were computed here
    assert [m[1] for m in fake.sent if m[0] == "taking"] == [3, 4]
    assert not fake.messages and not ahead.got
