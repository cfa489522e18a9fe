"""The figures (tools/figures.py) on a small real mission: what each must show, read from
the matplotlib artists (not pixels)."""

from __future__ import annotations

import copy
import dataclasses
import re
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from matplotlib.collections import QuadMesh
from matplotlib.patches import Circle
from matplotlib.quiver import Quiver

from engine.scenario import parse_scenario
from maps.grid import OccupancyGrid
from tools import figures
from engine.mission import plan_mission

matplotlib.use("Agg")
ROOT = Path(__file__).resolve().parent.parent
CHART = ROOT / "maps" / "charts" / "benoits_cove.png"
DM = re.compile(r"^\d+\u00b0\d\d(\.\d)?'[NSEW]$")


@pytest.fixture(scope="module")
def mission(taichi_arch):
    sc = parse_scenario({
        "chart": {"image": str(CHART)},
        "start": [2095.0, 305.0, 10.0],
        "goals": [[345.0, 2455.0, 30.0], [2245.0, 1605.0, 20.0]],
        "current": {"random": {"count": 5, "seed": 3, "max_speed": 1.2}},
        "obstacles": {"random": {"count": [4, 7], "seed": 5}, "k_sigma": 2.0},
        "planner": {"population": 20, "iterations": 10, "control_points": 4, "seed": 1},
    }, ROOT)
    return plan_mission(sc, arch=taichi_arch, refine=False)


@pytest.fixture()
def close_all():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def _no_overlap(a, b):
    return a.x1 <= b.x0 or b.x1 <= a.x0 or a.y1 <= b.y0 or b.y1 <= a.y0


def _legend_clear_of_the_map(fig, ax):
    fig.canvas.draw()
    leg = ax.get_legend().get_window_extent()
    return _no_overlap(leg, ax.get_window_extent())


def test_write_figures_writes_every_png(mission, tmp_path):
    names = figures.write_figures(mission, tmp_path)
    assert names == ["fig1_chart.png", "fig2_current.png", "fig3_scenario.png", "fig4_3d.png",
                     "fig5_convergence.png", "fig6_kinematics.png"]
    for n in names:
        data = (tmp_path / n).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, n


@pytest.mark.parametrize("name", list(figures.FIGURES))
def test_one_render_save_is_matplotlibs_tight_save(mission, name, close_all):
    """_save crops to the tight box computed once (no dry-run draw): the same pixels, the
    same size, as savefig(bbox_inches="tight"), so no label is cut."""
    import io

    from PIL import Image

    ours = io.BytesIO()
    figures._save(figures.FIGURES[name](mission), ours)
    theirs = io.BytesIO()
    figures.FIGURES[name](mission).savefig(theirs, dpi=figures.DPI, bbox_inches="tight")
    a, b = (np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGBA"))
            for buf in (ours, theirs))
    assert a.shape == b.shape and np.array_equal(a, b)


def test_figures_drawn_ahead_are_the_figures_drawn_at_the_end(mission, tmp_path):
    """PreDrawn (a forked child, into memory) gives the same PNG bytes as drawing them
    here, and write_figures with them writes the same files as without."""
    ahead = figures.PreDrawn(mission)
    got = ahead.collect()
    assert sorted(got) == sorted(figures.BEFORE_REFINEMENT)
    for name, png in got.items():
        assert png == figures._png_bytes(mission, name), name
    plain, with_ahead = tmp_path / "plain", tmp_path / "ahead"
    plain.mkdir()
    with_ahead.mkdir()
    names = figures.write_figures(mission, plain)
    assert figures.write_figures(mission, with_ahead, drawn=ahead) == names
    for n in names:
        assert (plain / n).read_bytes() == (with_ahead / n).read_bytes(), n


def test_figures_drawn_ahead_and_not_wanted_end_quietly(mission, capfd):
    ahead = figures.PreDrawn(mission)
    process = ahead.process
    ahead.close()  # before collecting: the run stopped (an error, a signal)
    assert ahead.process is None and not process.is_alive()
    assert "Traceback" not in capfd.readouterr().err


def _refined_copy(mission):
    """The mission with changed paths (as a refinement would change them): the child drew
    ahead from the one before, the figures after must be of this one."""
    after = copy.copy(mission)
    after.goals = []
    for g in mission.goals:
        h = copy.copy(g)
        h.xyz = g.xyz + np.array([3.0, -2.0, 1.0])
        h.t = g.t * 1.01
        h.evaluation = copy.copy(g.evaluation)
        object.__setattr__(h.evaluation, "time_s", float(h.t[-1]))  # travel_time_s
        object.__setattr__(h.evaluation, "u", np.asarray(g.evaluation.u) * 0.98)  # Fig. 6
        after.goals.append(h)
    return after


def _written_here_and_with(after, ahead, tmp_path):
    """All six figures of ``after`` drawn here and with ``ahead`` (a PreDrawn to be sent
    ``after``): the same PNG bytes. Returns the folder of those drawn here."""
    plain, with_ahead = tmp_path / "plain", tmp_path / "ahead"
    plain.mkdir()
    with_ahead.mkdir()
    names = figures.write_figures(after, plain)
    job = figures.FigureJob(after, with_ahead, drawn=ahead)
    assert sorted(ahead.ready) == sorted(figures.BEFORE_REFINEMENT + figures.AFTER_REFINEMENT)
    # Fig. 2, 3, 4, 6 shared out: its own child takes from the start, drawn's once free
    assert job.shares is ahead.shares and job.theirs == list(figures.AFTER_REFINEMENT)
    assert job.ours == []  # this process writes the other files meanwhile
    assert job.finish() == names
    for n in names:
        assert (plain / n).read_bytes() == (with_ahead / n).read_bytes(), n
    return plain


def test_figures_drawn_later_by_the_same_child_are_the_figures_drawn_here(mission, tmp_path):
    """PreDrawn(later=...) draws its later figures (Fig. 2) of the mission sent to it (not
    of the one it started from): every PNG byte-identical to drawing them all here."""
    after = _refined_copy(mission)
    ahead = figures.PreDrawn(mission, later=figures.AFTER_REFINEMENT)
    assert ahead.ready == figures.BEFORE_REFINEMENT  # the later ones only once sent
    plain = _written_here_and_with(after, ahead, tmp_path)
    # and they are the refined paths' figures, not the ones drawn from
    assert (plain / "fig2_current.png").read_bytes() != figures._png_bytes(
        mission, "fig2_current.png")


def test_fig1_drawn_idle_from_the_world_then_the_rest(mission, tmp_path):
    """The CLI's layout: Fig. 1 from the world alone (IdleDrawn, plan_mission's on_world),
    Fig. 5 by PreDrawn's child (given Fig. 1), Fig. 2 and 6 of the refined paths by the
    same child (send), Fig. 3 and 4 by the end child: every PNG byte-identical to drawing
    all six here, each of the mission it was given."""
    world_only = dataclasses.replace(mission, goals=[])
    after = _refined_copy(mission)
    idle = figures.IdleDrawn(world_only)
    idle.process.join(timeout=120)  # drawn, in the pipe, ended
    got = idle.take()
    assert sorted(got) == list(figures.WORLD_ONLY) and idle.process is None
    ahead = figures.PreDrawn(mission, names=figures.BEFORE_REFINEMENT,
                             later=figures.AFTER_REFINEMENT, given=got)
    assert ahead.names == ("fig5_convergence.png",)  # Fig. 1 is not drawn again
    plain = _written_here_and_with(after, ahead, tmp_path)
    # Fig. 6 is of the refined paths (sent), not of the mission the child started from
    assert (plain / "fig6_kinematics.png").read_bytes() != figures._png_bytes(
        mission, "fig6_kinematics.png")


def test_fig1_not_ready_or_failed_is_left_to_the_others(mission):
    """take() does not wait: a child still drawing is ended and gives nothing, as does one
    whose drawing failed (the figure is then drawn again where its error is said)."""
    slow = figures.IdleDrawn(dataclasses.replace(mission, goals=[]))
    process = slow.process
    assert slow.take() == {}  # asked at once: not drawn yet
    assert slow.process is None and not process.is_alive()
    broken = figures.IdleDrawn(dataclasses.replace(mission, goals=[], world=None))
    broken.process.join(timeout=120)
    assert broken.take() == {}
    figures.IdleDrawn(mission).close()  # closed untaken: ends quietly


def test_shares_are_each_taken_once_by_whoever_asks():
    """Processes forked after the shares (and this one) each take the next figure nobody
    has taken: together every one exactly once, then None for all."""
    import multiprocessing as mp

    names = tuple(f"f{k}" for k in range(40))
    shares = figures._Shares(names)
    ctx = mp.get_context("fork")
    out = ctx.SimpleQueue()

    def take_all():
        got = []
        while (n := shares.take()) is not None:
            got.append(n)
        out.put(got)

    kids = [ctx.Process(target=take_all) for _ in range(3)]
    for k in kids:
        k.start()
    here = []
    while (n := shares.take()) is not None:
        here.append(n)
    for k in kids:
        k.join()
    taken = here + [n for _ in kids for n in out.get()]
    assert sorted(taken) == sorted(names) and shares.take() is None
    shares.close()
    assert shares.take() is None


def test_shares_not_taken_by_a_busy_child_are_drawn_by_the_others(mission, tmp_path,
                                                                  monkeypatch):
    """PreDrawn's child still drawing its own figure (Fig. 5, made slow in it) when the
    job starts: the job's child takes the shared figures (whoever takes which, every PNG
    is as drawn here); without fork for the job (jobs=1) this process takes them."""
    import time

    after = _refined_copy(mission)
    slow = figures.FIGURES["fig5_convergence.png"]
    monkeypatch.setitem(figures.FIGURES, "fig5_convergence.png",
                        lambda m: time.sleep(3.0) or slow(m))
    ahead = figures.PreDrawn(mission, names=figures.BEFORE_REFINEMENT,
                             later=figures.AFTER_REFINEMENT)
    monkeypatch.setitem(figures.FIGURES, "fig5_convergence.png", slow)
    plain = _written_here_and_with(after, ahead, tmp_path)
    monkeypatch.setitem(figures.FIGURES, "fig5_convergence.png",
                        lambda m: time.sleep(3.0) or slow(m))
    ahead = figures.PreDrawn(mission, names=figures.BEFORE_REFINEMENT,
                             later=figures.AFTER_REFINEMENT)
    monkeypatch.setitem(figures.FIGURES, "fig5_convergence.png", slow)
    alone = tmp_path / "alone"
    alone.mkdir()
    job = figures.FigureJob(after, alone, jobs=1, drawn=ahead)
    assert job.child is None and job.shares is ahead.shares
    names = job.finish()
    for n in names:
        assert (plain / n).read_bytes() == (alone / n).read_bytes(), n


def test_figures_drawn_later_but_never_sent(mission, capfd):
    """Collected without the refined mission: the child gives the figures drawn ahead and
    does not wait; closed before: it ends quietly."""
    ahead = figures.PreDrawn(mission, later=figures.AFTER_REFINEMENT)
    got = ahead.collect()
    assert sorted(got) == sorted(figures.BEFORE_REFINEMENT)
    ahead = figures.PreDrawn(mission, later=figures.AFTER_REFINEMENT)
    process = ahead.process
    ahead.send(mission)
    ahead.close()  # sent, not collected: the run stopped
    assert ahead.process is None and not process.is_alive()
    assert "Traceback" not in capfd.readouterr().err


def test_figures_drawn_later_fail_loudly(mission):
    after = _refined_copy(mission)
    after.goals[0].xyz = None  # the child cannot draw the paths
    ahead = figures.PreDrawn(mission, later=figures.AFTER_REFINEMENT)
    ahead.send(after)
    with pytest.raises(RuntimeError, match="drawing figures"):
        ahead.collect()
    assert ahead.process is None


def test_graticule_labels_are_degrees_minutes_at_their_latlon(mission, close_all):
    fig = figures.draw_current(mission)
    ax = fig.axes[0]
    grid = mission.world.grid
    secondary = [c for c in ax.child_axes]
    assert len(secondary) == 2
    top = next(s for s in secondary if s.get_label() == "longitude graticule")
    right = next(s for s in secondary if s.get_label() == "latitude graticule")
    xm, ym = grid.extent_m
    for pos, lab in zip(top.get_xticks(), top.get_xticklabels()):
        text = lab.get_text()
        assert DM.match(text), text
        d, m = re.match(r"(\d+)\u00b0([\d.]+)'", text).groups()
        lon = -(int(d) + float(m) / 60.0)  # W
        assert grid.xy_to_latlon(np.array([xm, pos]))[1] == pytest.approx(lon, abs=1e-6)
    for pos, lab in zip(right.get_yticks(), right.get_yticklabels()):
        text = lab.get_text()
        assert DM.match(text) and text.endswith("N"), text
        d, m = re.match(r"(\d+)\u00b0([\d.]+)'", text).groups()
        assert grid.xy_to_latlon(np.array([pos, ym]))[0] == pytest.approx(int(d) + float(m) / 60,
                                                                          abs=1e-6)
    assert figures._dm(-58.1441, "E", "W", 1) == "58\u00b009'W"
    assert figures._dm(49.0425, "N", "S", 0.5) == "49\u00b002.5'N"


def test_fig2_arrows_only_over_water_perceptual_colours_key_and_legend_off_the_map(mission,
                                                                                    close_all):
    fig = figures.draw_current(mission)
    ax = fig.axes[0]
    (q,) = [c for c in ax.collections if isinstance(c, Quiver)]
    yx = q.get_offsets()  # (east, north)
    assert len(yx) > 100
    assert mission.world.grid.is_free(yx[:, ::-1]).all()
    (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
    assert mesh.get_cmap().name == "viridis"
    assert any(type(a).__name__ == "QuiverKey" for a in ax.get_children())
    assert _legend_clear_of_the_map(fig, ax)


def test_fig3_discs_whole_times_per_goal_and_legend_off_the_map(mission, close_all):
    fig = figures.draw_scenario(mission)
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    assert circles
    for c in circles:
        (cx, cy), r = c.center, c.radius
        assert x0 <= cx - r and cx + r <= x1 and y0 <= cy - r and cy + r <= y1
    texts = {t.get_text() for t in ax.texts}
    for g in mission.goals:  # each goal's own instants, up to its own arrival
        for t in np.linspace(0, g.travel_time_s, 4)[1:-1]:
            assert f"{t:.0f} s" in texts
    assert _legend_clear_of_the_map(fig, ax)


def test_fig4_land_filled_markers_and_exaggeration(mission, close_all):
    fig = figures.draw_3d(mission)
    ax = fig.axes[0]
    title = ax.get_title()
    ex = float(re.search(r"vertical exaggeration (\d+(?:\.\d+)?)x", title).group(1))
    bx, by, bz = ax.get_box_aspect()
    zbot = max(ax.get_zlim())
    xm, ym = mission.world.grid.extent_m
    assert (bz / by) == pytest.approx(zbot * ex / xm, rel=1e-6)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "start" in labels and any("land" in s for s in labels)
    assert any("static obstacle" in s for s in labels)
    # land as filled polygons, not a scatter
    from mpl_toolkits.mplot3d.art3d import Path3DCollection, Poly3DCollection

    assert any(isinstance(c, Poly3DCollection) for c in ax.collections)
    stars = [c for c in ax.collections if isinstance(c, Path3DCollection)]
    assert len(stars) == len(mission.goals) + 1  # a marker per goal and the start


def test_fig5_says_when_a_member_was_seeded(mission, close_all):
    fig = figures.draw_convergence(mission)
    assert any("seeded from the reference route" in t.get_text() for t in fig.axes[0].texts)
    unseeded = copy.copy(mission)
    unseeded.scenario = dataclasses.replace(
        mission.scenario, planner=dataclasses.replace(mission.scenario.planner,
                                                      seed_from_reference=False))
    fig = figures.draw_convergence(unseeded)
    assert not any("seeded" in t.get_text() for t in fig.axes[0].texts)


def test_fig6_neutral_limits_and_ranges_that_show_the_data(mission, close_all):
    fig = figures.draw_kinematics(mission)
    axes = fig.axes[:5]
    goal_colours = {matplotlib.colors.to_hex(c) for c in figures.PATH_COLOURS}
    min_span = [0.05, 0.05, 0.5, 0.5, 2.0]  # m/s, m/s, deg, deg/s, m: the flattest allowed
    for ax, floor in zip(axes, min_span):
        lo, hi = sorted(ax.get_ylim())
        data = np.concatenate([ln.get_ydata() for ln in ax.lines
                               if ln.get_label().startswith("goal")])
        assert lo <= data.min() and data.max() <= hi
        # the traces fill at least a quarter of the panel (or of the smallest span shown)
        assert hi - lo <= 4.0 * max(data.max() - data.min(), floor)
        limits = [ln for ln in ax.lines if not ln.get_label().startswith("goal")]
        for ln in limits:
            assert matplotlib.colors.to_hex(ln.get_color()) not in goal_colours
            assert lo <= ln.get_ydata()[0] <= hi
        notes = " ".join(t.get_text() for t in ax.texts)
        veh = mission.world.vehicle
        if ax is axes[2]:  # pitch: +-20 deg does not fit beside a nearly level path
            assert f"\u00b1{np.degrees(veh.pitch_max_rad):g}" in notes and "off scale" in notes


def test_fig1_panels_and_without_the_chart_image_or_georeference(mission, close_all):
    fig = figures.draw_chart(mission)
    maps_ = [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.get_images()]
    assert len(maps_) == 3
    bare = copy.copy(mission)
    g = mission.world.grid
    bare.world = dataclasses.replace(mission.world, grid=OccupancyGrid(g.free, g.meters_per_pixel))
    bare.scenario = dataclasses.replace(mission.scenario, chart=None)
    fig = figures.draw_chart(bare)
    maps_ = [ax for ax in fig.axes if ax.get_images() and ax.get_xlabel()]
    assert len(maps_) == 2
    assert all(not ax.child_axes for ax in maps_)  # no graticule without a georeference
    for draw in (figures.draw_current, figures.draw_scenario):
        assert not draw(bare).axes[0].child_axes


def test_path_json_with_its_goals_encoded_during_the_figures_is_json_dumps(mission, tmp_path):
    """write_mission encodes path.json's goals while the figures are drawn and puts them
    into the rest afterwards: the same text as json.dumps(document, indent=1)."""
    import json

    from tools import plan_cli

    checks = plan_cli.final_checks(mission)
    files = plan_cli.write_mission(mission, tmp_path / "out", checks=checks)
    assert set(figures.FIGURES) <= set(files)
    text = (tmp_path / "out" / "path.json").read_text()
    assert text == json.dumps(json.loads(text), indent=1)
    doc = json.loads(text)
    assert len(doc["goals"]) == len(mission.goals) and doc["manifest"]
    exports = {g["index"]: g.get("exports", {}) for g in doc["goals"]}
    ahead = plan_cli._goals_json(mission, checks, exports)
    assert plan_cli._document_json(doc, ahead) == json.dumps(doc, indent=1)
    assert ahead[0] == doc["goals"]  # the ahead goals were used, not the fallback


def test_path_json_goals_with_path_csvs_waypoints_are_as_made_anew(mission, tmp_path):
    """write_mission hands path.csv's waypoints to path.json's goals: the same goals as
    made anew, without and with figures (in-process documents through json.dumps); with a
    departure time path.json's own (with "utc") are made."""
    import dataclasses
    import json

    from engine.documents import goals_document, waypoints_from_evaluation
    from tools import plan_cli

    checks = plan_cli.final_checks(mission)
    made = {g.index: waypoints_from_evaluation(g.evaluation) for g in mission.goals}
    assert goals_document(mission, checks, waypoints=made) == goals_document(mission, checks)
    assert goals_document(mission, checks, waypoints=made)[0]["waypoints"] is made[1]
    timed = copy.copy(mission)
    timed.world = dataclasses.replace(mission.world, depart="2026-01-02T03:04:05Z")
    got = goals_document(timed, checks, waypoints=made)
    assert got == goals_document(timed, checks) and "utc" in got[0]["waypoints"][0]
    texts = []
    for fig in (False, True):
        out = tmp_path / f"out{fig}"
        plan_cli.write_mission(mission, out, checks=checks, figures=fig)
        doc = json.loads((out / "path.json").read_text())
        exports = {g["index"]: g.get("exports", {}) for g in doc["goals"]}
        fresh = json.loads(json.dumps(goals_document(mission, checks, exports)))
        assert doc["goals"] == fresh
        texts.append(json.dumps(doc["goals"]))
    assert texts[0] == texts[1]
