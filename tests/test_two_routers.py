"""Boards on a second machine (issue 15): half the team behind a second Zenoh router.

The run's router lives in the `swarmform run` process (the world's session).  A second process runs
`swarmform router --listen B --connect A`, the way a second machine joins; a third runs
`swarmform board --id 5-9 --connect B`, five boards in one session that only know router B.  The
other five boards are the run's own workers on router A.  Lockstep with loss is deterministic, so
the split run must equal the single-router run tick for tick.  Everything is on loopback, and every
process has a hang guard and a --max-s of its own.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from tools import HANG_GUARD_S

from swarmform.hil_sim.server import RadioConfig
from swarmform.hil_sim.templates import builtin
from swarmform.runtime.run import RunSpec, free_port, run

N, TICKS = 10, 40
FAR = tuple(range(5, 10))  # the boards behind the second router


@pytest.fixture(scope="module")
def f32(n10_export):
    from tools import require

    require("gcc")
    return n10_export("f32")


def _spec(model, **kw) -> RunSpec:
    return RunSpec(n=N, templates=[builtin("triangular", N)], model=model, status=False, horizon=TICKS,
                   radio=RadioConfig(loss=0.2), join_timeout_s=HANG_GUARD_S, **kw)


def _positions(log_path) -> list:
    return [json.loads(x)["pos"] for x in open(log_path) if '"tick"' in x]


def _until_listening(port: int) -> None:
    """Return once something accepts TCP connections on 127.0.0.1:port (hang guard: HANG_GUARD_S)."""
    import socket

    end = time.monotonic() + HANG_GUARD_S
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise AssertionError(f"nothing listens on port {port}")


def test_ten_boards_over_two_routers_equal_the_single_router_run(f32, tmp_path):
    ref = run(_spec(f32), log_path=str(tmp_path / "one.jsonl"))

    a, b = free_port(), free_port()
    spec = _spec(f32, listen=f"tcp/127.0.0.1:{a}", external=FAR)
    box: dict = {}
    world = threading.Thread(target=lambda: box.update(rr=run(spec, log_path=str(tmp_path / "two.jsonl"))))
    world.start()
    _until_listening(a)  # router A (inside the run) accepts connections before router B dials it
    cli = [sys.executable, "-m", "swarmform.cli"]
    router = subprocess.Popen([*cli, "router", "--listen", f"tcp/127.0.0.1:{b}", "--connect",
                               f"tcp/127.0.0.1:{a}", "--max-s", str(HANG_GUARD_S)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    boards = None
    try:
        assert "listening on" in router.stdout.readline()
        boards = subprocess.Popen([*cli, "board", "--id", f"{FAR[0]}-{FAR[-1]}", "--connect",
                                   f"tcp/127.0.0.1:{b}", "--model", str(f32), "--max-s", str(HANG_GUARD_S)],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        world.join(timeout=HANG_GUARD_S)  # hang guard; the run's end stops the boards
        assert not world.is_alive() and "rr" in box
        out, _ = boards.communicate(timeout=HANG_GUARD_S)  # hang guard
        assert boards.returncode == 0, out
    finally:
        for p in (boards, router):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(timeout=HANG_GUARD_S)  # hang guard
    rr = box["rr"]
    ep = rr.episodes[0]
    assert ep["boards"] == N and ep["misses"] == 0 and ep["errors"] == 0 and rr.ticks == TICKS
    assert ep["lost"] > 0  # the radio dropped messages: equality below is not a loss-free accident
    assert np.array_equal(rr.results[0].finals[0], ref.results[0].finals[0])
    assert _positions(tmp_path / "two.jsonl") == _positions(tmp_path / "one.jsonl")


def test_board_ids_as_a_second_machine_names_them():
    from swarmform.runtime.commands import board_ids
    from swarmform.runtime.run import RunSpecError

    assert board_ids("3") == [3] and board_ids("5-9") == [5, 6, 7, 8, 9]
    assert board_ids("0-2,7") == [0, 1, 2, 7]
    for bad in ("", "x", "3,3", "1-0", "-1", "2-"):
        with pytest.raises(RunSpecError, match="--id"):
            board_ids(bad)
