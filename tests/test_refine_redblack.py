"""Red-black sweeps of the windowed refinement (refine/windowed.py): a sweep's windows in
stages that share no control point, solved by this process and one forked worker; the
result is the same on one process or two, merged in window order whoever finishes first,
and the worker never outlives the solve, an error or its parent."""

import dataclasses
import multiprocessing as mp
import os
import signal
import time

import numpy as np
import pytest

from engine.current import CurrentField, LambVortex
from engine.obstacles import ObstacleTracks
from engine.world import World
from refine.windowed import (PathRefiner, WindowedRefiner, WindowWorkerError, _stages,
                             _two_process_span, _WindowPool, route_ctrl,
                             worker_processes)
from test_refine_windowed import SMALL, VEH, _route, _strip

needs_fork = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")


def _gone(pid: int) -> bool:
    """True if process ``pid`` no longer runs (absent, or a zombie nobody reaped yet)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.startswith("State:") and "Z" in line.split()[1] for line in f)
    except FileNotFoundError:
        return True


def _wait_gone(pid: int, seconds: float = 10.0) -> bool:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        if _gone(pid):
            return True
        time.sleep(0.05)
    return _gone(pid)


@pytest.fixture(scope="module")
def strip_world():
    grid = _strip()
    current = CurrentField.from_vortices([LambVortex(150.0, 1000.0, 900.0, 200.0)], grid)
    return World(grid, current, ObstacleTracks.empty(), VEH)


def _solve(world, processes, settings=SMALL):
    refiner = PathRefiner(world, windows=settings, processes=processes)
    return refiner, refiner.solve(route_ctrl(_route(), 150.0))


def _same(a, b):
    assert a.success == b.success and a.message == b.message
    assert a.iterations == b.iterations and a.rounds == b.rounds
    assert np.array_equal(a.ctrl, b.ctrl) and np.array_equal(a.xyz, b.xyz)
    assert a.time_after_s == b.time_after_s
    keys = ("window", "pass", "round", "status", "iterations", "objective", "time_s")
    assert ([{k: e.get(k) for k in keys} for e in a.rounds_log]
            == [{k: e.get(k) for k in keys} for e in b.rounds_log])


def test_stages_are_red_black_and_share_no_control_point():
    reach = 12 + 4 + 1
    firsts = [1, 13, 25, 37, 49, 61, 73]
    assert _stages(firsts, reach) == [[1, 3, 5], [0, 2, 4, 6]]  # odd windows first
    # the last window, ending at the goal, overlaps the two before it: a third stage
    firsts = [1, 13, 25, 37, 49, 53]
    stages = _stages(firsts, reach)
    assert stages == [[1, 3], [0, 2, 4], [5]]
    for st in stages:
        assert all(abs(firsts[i] - firsts[j]) >= reach for i in st for j in st if i < j)
    assert sorted(sum(stages, [])) == list(range(len(firsts)))
    # a window that keeps the exact order: after every earlier window, and its
    # later neighbour after it
    firsts = [1, 13, 25, 37, 49]
    stages = _stages(firsts, reach, [False, False, True, False, False])
    where = {j: s for s, st in enumerate(stages) for j in st}
    assert all(where[i] < where[2] for i in (0, 1)) and where[3] > where[2]
    # every window exact: the sequential order
    assert _stages(firsts, reach, [True] * 5) == [[j] for j in range(5)]
    assert _stages([7], reach) == [[0]]


def test_sequential_setting_gives_one_window_per_stage(strip_world):
    refiner = WindowedRefiner(strip_world, windows=dataclasses.replace(SMALL,
                                                                       red_black=False))
    todo = refiner._windows(refiner.global_ctrl(route_ctrl(_route(), 150.0)))
    assert refiner._stages(None, todo) == [[i] for i in range(len(todo))]


@needs_fork
def test_red_black_result_is_the_same_on_one_or_two_processes(strip_world):
    """The same windows, stages and merge order: byte-identical paths whichever process
    solved which window; the worker was started, and is gone after the solve."""
    r1, one = _solve(strip_world, 1)
    r2, two = _solve(strip_world, 2)
    assert one.success, one.message
    assert r1.windowed.last_pool.started == []
    assert len(r2.windowed.last_pool.started) == 1
    assert (one.processes, two.processes) == (1, 2)
    _same(one, two)
    assert all(_gone(pid) for pid in r2.windowed.last_pool.started)


def test_a_path_of_few_windows_forks_no_worker_and_gives_the_same_path(strip_world,
                                                                     monkeypatch):
    """Below WORKER_MIN_WINDOWS windows this process solves them all (a worker costs more
    than it saves on a few): no worker forked even when two processes are allowed, and
    the path is the one two processes give."""
    import refine.windowed as W

    r2, two = _solve(strip_world, 2)
    n = len(r2.windowed._windows(r2.windowed.global_ctrl(route_ctrl(_route(), 150.0))))
    assert n >= W.WORKER_MIN_WINDOWS and len(r2.windowed.last_pool.started) == 1
    monkeypatch.setattr(W, "WORKER_MIN_WINDOWS", n + 1)
    r1, one = _solve(strip_world, 2)
    assert r1.windowed.last_pool.started == [] and one.processes == 1
    _same(one, two)


def test_default_process_count():
    assert worker_processes() in (1, 2)
    if not hasattr(os, "fork"):
        assert worker_processes() == 1


class _Sleepy:
    """A stand-in refiner: task t sleeps t seconds and says who solved it."""

    def _solve_task(self, cur, task):
        time.sleep(task)
        return task, os.getpid(), float(cur.sum())


@needs_fork
def test_results_come_back_in_window_order_whoever_finishes_first():
    tasks = [0.3, 0.0, 0.2, 0.0, 0.1, 0.0]
    with _WindowPool(_Sleepy(), 2) as pool:
        out = pool.solve(np.ones(3), tasks)
        pid = pool.started[0]
    assert [o[0] for o in out] == tasks
    assert out[0][1] == os.getpid()  # the first is this process's
    assert all(o[2] == 3.0 for o in out)
    assert _wait_gone(pid)
    tasks = [0.0, 0.3, 0.0, 0.2]
    with _WindowPool(_Sleepy(), 2) as pool:
        assert [o[0] for o in pool.solve(np.zeros(3), tasks)] == tasks


@needs_fork
def test_a_free_process_takes_the_next_window_nobody_has_taken():
    # this process holds the first window for 1 s: the worker takes every other one
    # (assigned by place, as before, it would have had only the odd ones)
    tasks = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    with _WindowPool(_Sleepy(), 2) as pool:
        out = pool.solve(np.ones(3), tasks)
        pid = pool.started[0]
        assert [o[1] for o in out] == [os.getpid()] + [pid] * 5
        # and the next stage starts over (the counter is reset): the same again
        out = pool.solve(np.ones(3), tasks[:3])
        assert [o[1] for o in out] == [os.getpid(), pid, pid]
    assert [o[0] for o in out] == tasks[:3]


def test_two_process_span_is_the_greedy_schedule():
    assert _two_process_span([]) == 0.0
    assert _two_process_span([3.0]) == 3.0
    assert _two_process_span([3.0, 1.0, 1.0, 1.0]) == 3.0
    assert _two_process_span([1.0, 1.0, 1.0, 1.0, 2.0]) == 4.0


class _Failing:
    def __init__(self, parent):
        self.parent = parent

    def _solve_task(self, cur, task):
        if task == "slow" and os.getpid() == self.parent:
            time.sleep(1.0)  # the worker takes the next one meanwhile
        if os.getpid() != self.parent and task == "bad":
            raise ValueError("window 3 exploded")
        if os.getpid() == self.parent and task == "bad-here":
            raise KeyError("here")
        return task


@needs_fork
def test_the_worker_is_gone_after_an_error_in_it_or_here():
    pool = _WindowPool(_Failing(os.getpid()), 2)
    with pytest.raises(WindowWorkerError, match="window 3 exploded"):
        with pool:
            pool.solve(None, ["slow", "bad"])
    assert len(pool.started) == 1 and _wait_gone(pool.started[0])
    pool = _WindowPool(_Failing(os.getpid()), 2)
    with pytest.raises(KeyError):
        with pool:
            pool.solve(None, ["ok", "ok"])
            pool.solve(None, ["bad-here", "ok"])
    assert len(pool.started) == 1 and _wait_gone(pool.started[0])


@needs_fork
def test_a_window_error_in_the_worker_reaches_the_caller_and_leaves_no_worker(
        strip_world, monkeypatch):
    parent = os.getpid()
    solve_task = WindowedRefiner._solve_task

    def fail_there(self, cur, task):
        if os.getpid() != parent:
            raise RuntimeError("no solve in the worker")
        return solve_task(self, cur, task)

    monkeypatch.setattr(WindowedRefiner, "_solve_task", fail_there)
    refiner = PathRefiner(strip_world, windows=SMALL, processes=2)
    with pytest.raises(WindowWorkerError, match="no solve in the worker"):
        refiner.solve(route_ctrl(_route(), 150.0))
    started = refiner.windowed.last_pool.started
    assert len(started) == 1 and _wait_gone(started[0])


def _hang_in_a_solve(path):
    """(spawned) A solve whose worker writes its pid to ``path`` and then hangs."""
    parent = os.getpid()

    def hang(self, cur, task):
        if os.getpid() != parent:
            with open(path, "w") as f:
                f.write(str(os.getpid()))
        time.sleep(120)

    WindowedRefiner._solve_task = hang
    grid = _strip()
    world = World(grid, CurrentField.zeros(grid), ObstacleTracks.empty(), VEH)
    PathRefiner(world, windows=SMALL, processes=2).solve(route_ctrl(_route(), 150.0))


@needs_fork
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs Linux's /proc")
def test_the_worker_dies_with_its_parent_on_sigterm(tmp_path):
    path = tmp_path / "worker.pid"
    proc = mp.get_context("spawn").Process(target=_hang_in_a_solve, args=(str(path),))
    proc.start()
    try:
        t_end = time.monotonic() + 120
        while not (path.exists() and path.read_text()) and time.monotonic() < t_end:
            assert proc.is_alive(), proc.exitcode
            time.sleep(0.1)
        pid = int(path.read_text())
        assert not _gone(pid)
        os.kill(proc.pid, signal.SIGTERM)
        proc.join(timeout=10)
        assert proc.exitcode == -signal.SIGTERM
        assert _wait_gone(pid)
    finally:
        if proc.is_alive():
            proc.kill()
            proc.join()


def test_processes_are_checked(strip_world):
    with pytest.raises(ValueError, match="processes"):
        _WindowPool(WindowedRefiner(strip_world, windows=SMALL), 3)
    with pytest.raises(ValueError, match="processes"):  # at once, not at the first long path
        PathRefiner(strip_world, windows=SMALL, processes=3)


def test_windows_near_a_moving_obstacle_keep_the_sequential_order():
    """A moving obstacle crossing the route: the windows whose path comes near its track
    are solved after every earlier window (their entry time decides where it is); the
    others stay red-black. Without moving obstacles every window is red-black."""
    from engine.evaluate import evaluate_path
    from engine.obstacles import MovingObstacle, build_tracks

    grid = _strip()
    route = _route()
    still = World(grid, CurrentField.zeros(grid), ObstacleTracks.empty(), VEH)
    k = int(np.searchsorted(np.asarray(evaluate_path(still, route).t), 600.0))
    x, y = route[k, :2]
    obs = MovingObstacle(x - 0.3 * 600.0, y, 25.0, (0.3, 0.0), drifts_with_current=False)
    world = World(grid, CurrentField.zeros(grid),
                  build_tracks([], [obs], CurrentField.zeros(grid), 2000.0), VEH)
    settings = dataclasses.replace(SMALL, free=8, step=8)
    for w, expect_exact in ((still, False), (world, True)):
        refiner = WindowedRefiner(w, windows=settings)
        cur = refiner.global_ctrl(route_ctrl(route, 150.0))
        todo = refiner._windows(cur)
        stages = refiner._stages(cur, todo)
        where = {j: s for s, st in enumerate(stages) for j in st}
        if not expect_exact:
            assert len(stages) <= 3  # red-black (and the goal's window)
            continue
        near = [j for j, win in enumerate(todo)
                if refiner._near_track(_xyz(refiner, cur, win))]
        assert near and len(stages) > 3
        for j in near:
            assert all(where[i] < where[j] for i in range(j))


def _xyz(refiner, cur, win):
    from engine.bspline import clamped_knots

    from refine.windowed import _basis

    n = cur.shape[0]
    B = _basis(win.u, clamped_knots(n, refiner.order), refiner.order, win.cols)
    return B @ cur[np.clip(win.cols, 0, n - 1)]


@needs_fork
def test_a_worker_that_dies_holding_the_counter_does_not_hang_this_process():
    from refine.windowed import _Counter

    counter = _Counter()
    pid = os.fork()
    if pid == 0:  # takes the lock and dies with it held
        counter._lock.acquire()
        os._exit(0)
    time.sleep(0.2)

    def alive():
        try:
            return os.waitpid(pid, os.WNOHANG) == (0, 0)
        except ChildProcessError:
            return False

    with pytest.raises(WindowWorkerError, match="ended unexpectedly"):
        counter.take(3, alive=alive)
