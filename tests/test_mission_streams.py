"""The helper's Python-level output goes where its file descriptors go (the front door
collects them and shows them with -v only)."""

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str, tmp_path) -> tuple[str, str]:
    captured = tmp_path / "captured.txt"
    script = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(ROOT)!r})
        from engine.mission import _streams_to_fds
        terminal = os.dup(2)
        f = open({str(captured)!r}, "w")
        os.dup2(f.fileno(), 2)          # fd 2 collected, as the front door does
        sys.stderr = open(os.dup(terminal), "w", buffering=1)  # Python's stream not
        {code}
        sys.stderr.flush()
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    return captured.read_text(), done.stderr


def test_streams_follow_the_descriptors_once_pointed_there(tmp_path):
    got, terminal = _run("_streams_to_fds(); print('casadi says', file=sys.stderr)",
                         tmp_path)
    assert "casadi says" in got and "casadi says" not in terminal


def test_without_it_the_stream_writes_past_the_collection(tmp_path):
    # the case it mends: the inherited stream object writes to the terminal
    got, terminal = _run("print('casadi says', file=sys.stderr)", tmp_path)
    assert "casadi says" in terminal and "casadi says" not in got
