"""Campaigns (sim/campaign.py, tools/campaign.py): the statistics, the outputs, bad input,
and a campaign through a separately started Dask scheduler and worker that gives the
local cluster's results for the same seeds."""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sim.campaign import summarize, wilson_interval
from tools import campaign as cli

ROOT = Path(__file__).resolve().parent.parent
SMALL = ROOT / "tests" / "data" / "scenarios" / "closed_loop_small.json"
TIMING = ["sim_wall_s", "replan_wall_s", "replan_latencies_ms", "replan_latency_p95_ms"]


def test_wilson_interval_known_values():
    # Wilson (1927) 95 % intervals, worked by hand from the score formula
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(990, 1000) == pytest.approx((0.98169, 0.99457), abs=1e-4)


def _row(mode, success, contact="", lat=(), **kw):
    row = {"mode": mode, "success": success, "arrived": success or kw.pop("arrived", False),
           "collided": bool(contact), "contact": contact, "safety_violated": False,
           "min_land_clearance_m": 50.0, "min_obstacle_clearance_m": -1.0 if contact else 5.0,
           "travel_time_s": 100.0 if success else float("nan"), "planned_time_s": 100.0,
           "replans": len(lat), "replan_failures": 0, "replan_latencies_ms": list(lat),
           "sim_wall_s": 0.1, "replan_wall_s": 0.0, "trigger_schedule": len(lat)}
    row.update(kw)
    return row


def test_summarize_counts_and_rates():
    rows = ([_row("closed", True, lat=(10.0, 20.0, 30.0))] * 9
            + [_row("closed", False, "obstacle")]
            + [_row("open", True)] * 6 + [_row("open", False, "land")] * 3
            + [_row("open", False)])
    s = summarize(rows, 10.0)
    c, o = s["closed"], s["open"]
    assert c["trials"] == 10 and c["successes"] == 9 and c["success_rate"] == 0.9
    assert c["success_wilson95"] == pytest.approx(list(wilson_interval(9, 10)))
    assert c["contact_obstacle"] == 1 and c["contact_land"] == 0 and c["timeouts"] == 0
    assert c["replans_total"] == 27 and c["replan_latency_ms"]["p50"] == 20.0
    assert c["triggers"] == {"schedule": 27}
    assert o["successes"] == 6 and o["contact_land"] == 3 and o["timeouts"] == 1
    assert o["replan_latency_ms"]["p95"] is None


@pytest.mark.parametrize("argv, needle", [
    (["--scenario", "/nonexistent/x.json"], "scenario file not found"),
    (["--trials", "0"], "--trials must be >= 1"),
    (["--modes", "closed,sideways"], "--modes must be"),
    (["--scheduler", "127.0.0.1:8786"], "--scheduler must be an address"),
])
def test_bad_arguments_one_line_exit_2_no_output(tmp_path, capsys, argv, needle):
    out = tmp_path / "out"
    assert cli.main(argv + ["--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and needle in err and "\n" not in err
    assert not out.exists()


def test_bad_closed_loop_section_is_refused_before_any_worker(tmp_path, capsys):
    data = json.loads(SMALL.read_text())
    data["sensor"] = {"range_m": "far"}
    data["chart"]["image"] = str((SMALL.parent / data["chart"]["image"]).resolve())
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    assert cli.main(["--scenario", str(bad), "--out", str(tmp_path / "o"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == 'error: bad.json: sensor.range_m must be a number, got "far"'
    assert not (tmp_path / "o").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(*args):
    exe = shutil.which("dask")
    return [exe, *args] if exe else [sys.executable, "-m", "dask", *args]


def _read(out: Path):
    trials = pd.read_parquet(out / "trials.parquet")
    traj = pd.read_parquet(out / "trajectories.parquet")
    return trials, traj


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "camp"
    assert cli.main(["--scenario", str(SMALL), "--trials", "20", "--out", str(out),
                     "--workers", "2", "-q"]) == 0
    return out


def test_local_campaign_outputs(local_run):
    trials, traj = _read(local_run)
    assert sorted(trials["trial"].unique()) == list(range(20))
    assert set(trials["mode"]) == {"closed", "open"} and len(trials) == 40
    assert list(trials["seed"][trials["mode"] == "closed"]) == list(range(20))
    for col in ("arrived", "collided", "min_land_clearance_m", "min_obstacle_clearance_m",
                "travel_time_s", "replans", "replan_latencies_ms"):
        assert col in trials
    closed = trials[trials["mode"] == "closed"]
    assert (closed["replans"] > 0).all()
    assert closed["replan_latencies_ms"].map(len).sum() == (closed["replans"]
                                                           - closed["replan_failures"]).sum()
    assert set(traj.columns) == {"trial", "mode", "t", "x", "y", "z"}
    s = json.loads((local_run / "summary.json").read_text())
    for mode in ("closed", "open"):
        got = trials[trials["mode"] == mode]
        assert s["modes"][mode]["successes"] == int(got["success"].sum())
    assert s["campaign"]["n_workers"] == 2 and s["campaign"]["trials"] == 20
    html = (local_run / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 3
    assert "http://" not in html and "https://" not in html  # self-contained
    assert "Wilson 95 %" in html


def test_campaign_through_a_dask_scheduler_matches_the_local_run(local_run, tmp_path):
    """`dask scheduler` and one `dask worker` on 127.0.0.1 (free ports, separate
    processes), 20 trials through --scheduler: the same rows and trajectories as the
    LocalCluster run of the same seeds (timings aside)."""
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"]
                                     if env.get("PYTHONPATH") else "")
    env.setdefault("TI_OFFLINE_CACHE_FILE_PATH", str(ROOT / ".taichi_cache"))
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = []
    try:
        procs.append(subprocess.Popen(
            _dask("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"),
            env=env, cwd=tmp_path, stdout=open(logs / "s.out", "w"), stderr=subprocess.STDOUT))
        procs.append(subprocess.Popen(
            _dask("worker", addr, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                  "--host", "127.0.0.1", "--worker-port", str(_free_port()),
                  "--nanny-port", str(_free_port())),
            env=env, cwd=tmp_path, stdout=open(logs / "w.out", "w"), stderr=subprocess.STDOUT))
        from distributed import Client

        deadline = time.time() + 120
        while True:  # the scheduler takes a moment to listen
            try:
                with Client(addr, timeout="5s") as c:
                    c.wait_for_workers(1, timeout=120)
                break
            except (OSError, TimeoutError):
                if time.time() > deadline or any(p.poll() is not None for p in procs):
                    raise AssertionError("dask scheduler/worker did not start: "
                                         + (logs / "s.out").read_text()[-2000:]
                                         + (logs / "w.out").read_text()[-2000:])
                time.sleep(1.0)
        out = tmp_path / "remote"
        assert cli.main(["--scenario", str(SMALL), "--trials", "20", "--out", str(out),
                         "--scheduler", addr, "-q"]) == 0
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
    a, ta = _read(local_run)
    b, tb = _read(out)
    s = json.loads((out / "summary.json").read_text())
    assert s["campaign"]["scheduler"] == addr and s["campaign"]["n_workers"] == 1
    pd.testing.assert_frame_equal(a.drop(columns=TIMING), b.drop(columns=TIMING))
    pd.testing.assert_frame_equal(ta, tb)
    # the replans happened in both, as many (their wall times differ, of course)
    assert np.array_equal(a["replan_latencies_ms"].map(len), b["replan_latencies_ms"].map(len))
