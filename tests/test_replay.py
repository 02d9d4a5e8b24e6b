"""hil_sim.replay: a GIF of one episode from a real `swarmform run --record` log."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from swarmform.hil_sim.replay import ReplayError, estimate_heading, frame_ticks, read_log, write_replay


@pytest.fixture(scope="module")
def run_log(n10_export, tmp_path_factory):
    log = tmp_path_factory.mktemp("replay") / "run.jsonl"
    cmd = [sys.executable, "-m", "swarmform", "run", "--boards", "4", "--shape", "circular",
           "--episodes", "1", "--horizon", "20", "--model", str(n10_export("f32")), "--record", str(log)]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=600)
    return log


def test_gif_from_a_recorded_run(run_log, tmp_path):
    eps = read_log(run_log)
    assert [(e.shape, e.episode, len(e.ticks)) for e in eps] == [("circular", 0, 20)]
    out = tmp_path / "ep.gif"
    info = write_replay(run_log, out, max_frames=100, size_in=4.0, dpi=60)
    assert info["frames"] == 20 and info["ticks"] == 20
    with Image.open(out) as im:
        assert im.n_frames == 20
        assert im.size == info["size"]
    w, h = info["size"]
    assert w == 240 and abs(h - 60 * (0.95 + 0.94 * 4.0 + 0.35)) <= 1


def test_long_episodes_are_subsampled(run_log, tmp_path):
    out = tmp_path / "short.gif"
    info = write_replay(run_log, out, max_frames=7, size_in=3.0, dpi=50)
    with Image.open(out) as im:
        assert im.n_frames == info["frames"] == 7
    idx = frame_ticks(300, 100)
    assert len(idx) == 100 and idx[0] == 0 and idx[-1] == 299


def test_last_frame_png_and_cli(run_log, tmp_path):
    out = tmp_path / "last.png"
    res = subprocess.run([sys.executable, "-c",
                          "import sys, argparse; from swarmform.hil_sim import replay;"
                          "ap = argparse.ArgumentParser(); replay.add_replay_arguments(ap);"
                          "sys.exit(replay.cmd_replay(ap.parse_args(sys.argv[1:])))",
                          str(run_log), "--out", str(out)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "circular episode 0" in res.stdout and out.stat().st_size > 0


def test_heading_estimate_follows_travel_and_keeps_sign():
    # a robot driving backwards along +x while facing -x... and one turning left by 10 degrees a step
    t = np.arange(6)
    back = np.stack([-0.004 * t, 0 * t], 1)
    ang = np.deg2rad(10) * np.arange(1, 6)
    turn = np.concatenate([[[0, 0]], np.cumsum(0.005 * np.stack([np.cos(ang), np.sin(ang)], 1), 0)])
    pos = np.stack([back, turn], 1)  # (T, N, 2)
    h = estimate_heading(pos, start=np.array([0.0, 0.0]))
    assert np.allclose(h[1:, 0], 0.0)  # moving backwards (-x) while facing +x
    assert np.allclose(h[1:, 1], ang)


def test_bad_logs_are_named(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps({"episode_summary": {"episode": 0}}) + "\n")
    with pytest.raises(ReplayError, match="no tick lines"):
        read_log(bad)
    with pytest.raises(ReplayError, match="cannot read"):
        read_log(tmp_path / "missing.jsonl")
