"""The front door with a forecast file: --currents, --depart, scenario current.file,
path.json's current section and UTC times, and the one-line errors (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from test_cli import run as _run  # the front door in-process: (code, stdout, stderr)

ROOT = Path(__file__).resolve().parent.parent
CHART = ROOT / "maps" / "charts" / "benoits_cove.png"
SAMPLE = ROOT / "ocean" / "data" / "benoits_cove_currents.nc"
SMALL = {"population": 16, "iterations": 6, "control_points": 4, "seed": 1}


def _scenario(tmp_path, **over) -> Path:
    sc = {"chart": {"image": str(CHART)}, "start": [2095.0, 305.0, 10.0],
          "goals": [[2245.0, 1605.0, 15.0]], "planner": dict(SMALL)}
    sc.update(over)
    p = tmp_path / "scenario.json"
    p.write_text(json.dumps(sc))
    return p


def test_currents_and_depart_reach_path_json(tmp_path, capsys, taichi_arch):
    out = tmp_path / "out"
    sc = _scenario(tmp_path, planner={**SMALL, "population": 30, "iterations": 40})
    code, _, err = _run(["--scenario", sc, "--currents", SAMPLE,
                         "--depart", "2026-12-16T06:30:00+01:00", "--out", out, "-q",
                         "--no-figures", "--export", "gpx"], capsys)
    assert code == 0, err
    doc = json.loads((out / "path.json").read_text())
    cur = doc["current"]
    assert cur["source"] == "forecast file" and cur["file"] == str(SAMPLE.resolve())
    assert cur["variables"] == {"east": "uo", "north": "vo"}
    assert cur["depart"] == "2026-12-16T05:30:00Z" and cur["depth"] == "path"
    assert cur["varies_in_time"] and cur["varies_with_depth"] and cur["outlasts_file"] == []
    assert doc["scenario"]["current"]["file"] == str(SAMPLE.resolve())
    assert doc["scenario"]["depart"] == "2026-12-16T05:30:00Z"
    wps = doc["goals"][0]["waypoints"]
    assert wps[0]["utc"] == "2026-12-16T05:30:00Z"
    last = np.datetime64(wps[-1]["utc"].rstrip("Z"))
    dt = (last - np.datetime64("2026-12-16T05:30:00")) / np.timedelta64(1, "ms") / 1000
    assert dt == pytest.approx(wps[-1]["t"], abs=1e-3)
    # the timed exports carry the same departure
    assert "<time>2026-12-16T05:30:00" in (out / "path.gpx").read_text()


def test_scenario_current_file_relative_to_the_scenario_and_one_layer(tmp_path, capsys,
                                                                     taichi_arch):
    import shutil

    shutil.copy(SAMPLE, tmp_path / "fc.nc")
    out = tmp_path / "out"
    sc = _scenario(tmp_path, current={"file": "fc.nc", "depth": 20,
                                      "variables": {"east": "uo", "north": "vo"}})
    code, _, err = _run(["--scenario", sc, "--out", out, "-q", "--no-refine", "--export",
                         "none"], capsys)
    assert code == 0, err
    assert (out / "fig2_current.png").stat().st_size > 10_000  # drawn at several times
    cur = json.loads((out / "path.json").read_text())["current"]
    assert cur["depth"] == 20.0 and not cur["varies_with_depth"] and cur["varies_in_time"]
    assert cur["depart"] == "2026-12-16T00:00:00Z"  # the file's first time


def _hourly(path, lat0=49.0, lon0=-58.2, hours=3):
    lat = np.round(np.arange(lat0, lat0 + 0.1, 0.01), 6)
    lon = np.round(np.arange(lon0, lon0 + 0.16, 0.015), 6)
    sh = (hours, lat.size, lon.size)
    ds = xr.Dataset({"uo": (("time", "latitude", "longitude"), np.full(sh, 0.1, np.float32),
                            {"units": "m s-1"}),
                     "vo": (("time", "latitude", "longitude"), np.full(sh, 0.1, np.float32),
                            {"units": "m s-1"})},
                    coords={"time": ("time", np.arange(hours, dtype=float),
                                     {"units": "hours since 2026-12-16"}),
                            "latitude": lat, "longitude": lon})
    ds.to_netcdf(path)
    return path


@pytest.mark.parametrize("case,part", [
    ("not netcdf", "not a readable NetCDF file"),
    ("outside", "does not cover the chart"),
    ("depart after", "is outside the file's time range"),
    ("bad depart", "is not an ISO 8601 UTC time"),
    ("missing", "no such file"),
])
def test_bad_forecast_inputs_exit_2_with_one_line_and_nothing_written(tmp_path, capsys,
                                                                      case, part):
    out = tmp_path / "out"
    args = ["--scenario", _scenario(tmp_path), "--out", out, "-q", "--no-figures"]
    if case == "not netcdf":
        bad = tmp_path / "f.nc"
        bad.write_text("hello")
        args += ["--currents", bad]
    elif case == "outside":
        args += ["--currents", _hourly(tmp_path / "far.nc", lat0=40.0)]
    elif case == "depart after":
        args += ["--currents", _hourly(tmp_path / "h.nc"), "--depart", "2026-12-17T00:00Z"]
    elif case == "bad depart":
        args += ["--currents", SAMPLE, "--depart", "tomorrow"]
    else:
        args += ["--currents", tmp_path / "nope.nc"]
    code, _, err = _run(args, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and part in lines[0], err
    assert not out.exists()


def test_current_file_with_another_current_form_is_refused(tmp_path, capsys):
    sc = _scenario(tmp_path, current={"file": "x.nc", "uniform": [0.1, 0.2]})
    code, _, err = _run(["--scenario", sc, "--out", tmp_path / "o", "-q"], capsys)
    assert code == 2 and "give one of vortices, random, uniform or file" in err
    sc = _scenario(tmp_path, current={"uniform": [0.1, 0.2], "depth": 3})
    code, _, err = _run(["--scenario", sc, "--out", tmp_path / "o", "-q"], capsys)
    assert code == 2 and "current.depth belongs with current.file" in err


def test_depart_window_plans_each_departure_and_the_mission_at_the_best(tmp_path, capsys,
                                                                       taichi_arch):
    out = tmp_path / "out"
    sc = _scenario(tmp_path, planner={**SMALL, "population": 30, "iterations": 40})
    code, stdout, err = _run(["--scenario", sc, "--currents", SAMPLE, "--depart-window",
                              "2026-12-16T00:00Z,2026-12-16T06:00Z,3h", "--out", out,
                              "--export", "none"], capsys)
    assert code == 0, err
    doc = json.loads((out / "path.json").read_text())
    win = doc["departure_window"]
    assert [r["depart"] for r in win["departures"]] == [
        "2026-12-16T00:00:00Z", "2026-12-16T03:00:00Z", "2026-12-16T06:00:00Z"]
    ok = [r for r in win["departures"] if all(r["feasible"])] or win["departures"]
    assert win["best"] == min(ok, key=lambda r: r["total_s"])["depart"]
    assert doc["current"]["depart"] == win["best"]
    # the tide changes the travel time with the departure
    totals = [r["total_s"] for r in win["departures"]]
    assert max(totals) - min(totals) > 1.0
    assert f"best departure {win['best']}" in stdout
    assert "fig7_departures.png" in doc["files"]
    assert (out / "fig7_departures.png").stat().st_size > 10_000


@pytest.mark.parametrize("args,part", [
    (["--depart-window", "2026-12-16T00:00Z"], "must be START,END[,STEP]"),
    (["--depart-window", "2026-12-16T06:00Z,2026-12-16T00:00Z"], "is before START"),
    (["--depart-window", "2026-12-16T00:00Z,2026-12-16T06:00Z,0h"], "STEP must be"),
    (["--depart-window", "2026-12-16T00:00Z,2026-12-20T00:00Z,1h"], "at most 49"),
    (["--depart-window", "2026-12-16T00:00Z,2026-12-16T06:00Z", "--depart",
      "2026-12-16T00:00Z"], "not both"),
])
def test_depart_window_errors(tmp_path, capsys, args, part):
    code, _, err = _run(["--scenario", _scenario(tmp_path), "--currents", SAMPLE, *args,
                         "--out", tmp_path / "o", "-q"], capsys)
    assert code == 2 and part in err and len(err.strip().splitlines()) == 1, err
    code, _, err = _run(["--scenario", _scenario(tmp_path), "--depart-window",
                         "2026-12-16T00:00Z,2026-12-16T06:00Z", "--out", tmp_path / "o", "-q"],
                        capsys)
    assert code == 2 and "needs a current forecast" in err
