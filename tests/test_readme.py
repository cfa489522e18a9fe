"""The README's "Python API" snippet runs as written (on a faster copy of the default
scenario), and writes what it says."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _snippet() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, re.S)
    return code


def test_the_python_api_snippet_runs(tmp_path):
    code = _snippet()
    assert len(code.strip().splitlines()) <= 12  # "in about ten lines"
    # the default scenario, with its chart path made absolute and a smaller search
    data = json.loads((ROOT / "tools" / "default_scenario.json").read_text())
    data["chart"]["image"] = str((ROOT / "tools" / data["chart"]["image"]).resolve())
    data["planner"].update(population=24, iterations=15)
    (tmp_path / "tools").mkdir()
    (tmp_path / "tools" / "default_scenario.json").write_text(json.dumps(data))
    # as a user would: a fresh Python in a folder of their own, the package importable
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    printed = done.stdout.splitlines()
    assert [line.split(":")[0] for line in printed[:2]] == ["goal 1", "goal 2"]
    out = tmp_path / "plan_output"
    names = {p.name for p in out.iterdir()}
    assert {"path.json", "path.csv", "mission.plan", "mission_goal2.plan", "mission.moos",
            "mission.bhv", "path_ros.yaml", "path.kml", "fig3_scenario.png"} <= names
    assert "path.gpx" not in names and "path.geojson" not in names  # not asked for
    assert printed[-1].startswith("wrote path.json, ")
    assert set(printed[-1][len("wrote "):].split(", ")) == names
