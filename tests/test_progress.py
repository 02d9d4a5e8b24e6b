"""hil_sim.progress: a bar on a terminal, one start and one done line per stage in a pipe."""

from __future__ import annotations

import io
import subprocess
import sys

from swarmform.hil_sim.progress import progress


class FakeTTY(io.StringIO):
    def isatty(self):
        return True


def test_piped_stream_gets_a_start_and_a_done_line(monkeypatch):
    monkeypatch.delenv("SWARMFORM_PROGRESS", raising=False)
    buf = io.StringIO()
    assert list(progress(range(5), desc="calibration", unit="episode", stream=buf)) == list(range(5))
    with progress(total=30, desc="model triangular", unit="step", stream=buf) as bar:
        for _ in range(30):
            bar.update(1)
    lines = buf.getvalue().splitlines()
    assert lines[0] == "[calibration] start: 5 episodes"
    assert lines[1].startswith("[calibration] done: 5/5 episodes in ")
    assert lines[2] == "[model triangular] start: 30 steps"
    assert lines[3].startswith("[model triangular] done: 30/30 steps in ") and " steps/s)" in lines[3]
    assert len(lines) == 4


def test_resumed_stage_and_off(monkeypatch):
    monkeypatch.delenv("SWARMFORM_PROGRESS", raising=False)
    buf = io.StringIO()
    for _ in progress(range(3, 10), total=10, initial=3, desc="train bc", unit="iteration", stream=buf):
        pass
    lines = buf.getvalue().splitlines()
    assert len(lines) == 2 and "resuming at 3" in lines[0] and "done: 10/10 iterations" in lines[1]
    quiet = io.StringIO()
    list(progress(range(3), stream=quiet, disable=True))
    monkeypatch.setenv("SWARMFORM_PROGRESS", "off")
    list(progress(range(3), stream=quiet))
    assert quiet.getvalue() == ""


def test_terminal_gets_a_bar(monkeypatch):
    monkeypatch.delenv("SWARMFORM_PROGRESS", raising=False)
    tty = FakeTTY()
    list(progress(range(4), desc="eval", stream=tty, leave=True))
    out = tty.getvalue()
    assert "eval" in out and "4/4" in out and "start:" not in out


def test_teacher_piped_prints_one_pair_per_shape():
    res = subprocess.run([sys.executable, "-m", "swarmform", "teacher", "--n", "4", "--shape", "all",
                          "--seeds", "1", "--episodes", "2", "--horizon", "5"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    err = res.stderr.splitlines()
    for shape in ("triangular", "hexagonal", "circular", "rectangular"):
        assert f"[teacher {shape}] start: 5 steps" in err
        assert any(line.startswith(f"[teacher {shape}] done: 5/5 steps in ") for line in err)
