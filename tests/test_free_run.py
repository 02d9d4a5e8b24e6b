"""`swarmform run --clock free`: every board on its own clock, the world stepping on its own.

Each board (runtime/board.py BoardClock) ticks at 10 Hz off by a drift drawn board-side in
[-2 %, +2 %] with a random phase, senses with the latest sensing the world published under its own
tick counter, and sends its ACTION whenever its tick ends; the world steps physics every 100 ms of
its wall clock with each robot's last ACTION and routes every broadcast whatever its tick
(runtime/radio_relay.py FreeRouter).  Bounded by counts, never by speed: every wait is a hang guard.
"""

from __future__ import annotations

import numpy as np
import pytest
from tools import HANG_GUARD_S

from swarmform.hil_sim.server import EpisodeServer, RadioConfig
from swarmform.hil_sim.templates import builtin
from swarmform.runtime.board_clock import BoardClock
from swarmform.runtime.run import RunSpec, RunSpecError, run
from swarmform.runtime.wire_packing import restamp_sense, sense_frame
from swarmform.spec import protocol as P

SHAPE = "circular"


@pytest.fixture(scope="module")
def f32(n10_export):
    from tools import require

    require("gcc")
    return n10_export("f32")


def _spec(model, n: int, **kw) -> RunSpec:
    kw.setdefault("horizon", 30)
    return RunSpec(n=n, templates=[builtin(SHAPE, n)], model=model, mode="free", status=False, workers=1,
                   join_timeout_s=HANG_GUARD_S, **kw)


# ---- pieces -----------------------------------------------------------------------------------------
def test_a_restamped_sense_is_the_frame_of_the_boards_tick():
    server = EpisodeServer(builtin("hexagonal", 7), 4, 1, 10)
    server.step(np.full((7, 2), 0.5))
    for s in server.sense_all():
        assert restamp_sense(sense_frame(server.tick, s), 123456) == sense_frame(123456, s)
    with pytest.raises(P.ProtocolError):
        restamp_sense(P.encode("ACTION", {"tick": 1, "u": 0.0, "w": 0.0}), 2)


def test_a_board_clock_ticks_at_its_drifted_rate_and_skips_what_it_slept_through():
    c = BoardClock(seed=7, index=3, episode=0)
    assert -0.02 <= c.drift <= 0.02 and 0 <= c.phase < 1
    assert BoardClock(7, 3, 5).drift == c.drift and BoardClock(7, 3, 5).phase != c.phase  # crystal; phase
    assert len({BoardClock(7, i, 0).drift for i in range(8)}) == 8
    c.begin(100.0, 10.0)
    assert c.period == pytest.approx(0.1 / (1 + c.drift))
    assert c.take(100.0 + c.phase * c.period - 1e-6) is None
    got = [c.take(c.due_at(k)) for k in range(5)]
    assert got == [0, 1, 2, 3, 4] and c.skipped == 0
    assert c.take(c.due_at(4) + 1e-6) is None  # one tick per period
    assert c.take(c.due_at(9) + 1e-6) == 9 and c.skipped == 4  # a late wake-up: 5..8 not run


def test_a_locked_board_takes_its_first_tick_from_the_first_neighbour_it_hears():
    """Before its first tick a board with the phase lock ticks when a neighbour's layer-0 message
    comes (the team comes up in phase), and its later ticks keep that phase; after its first tick,
    or without the lock, a message only feeds the lock."""
    import numpy as np

    from swarmform.hil_sim.free_clocks import BatchedClocks

    c = BoardClock(seed=7, index=3, episode=2, sync=0.7)
    c.begin(0.0, 10.0)
    own = c.due_at(0)
    heard = own / 2
    c.heard(heard)
    assert c.due_at(0) == heard and c.take(heard) == 0
    assert c.due_at(1) == pytest.approx(heard + c.period)
    c.heard(heard + 0.01)  # after the first tick: an offset for the lock, no new first tick
    assert c.take(own) is None and c.take(c.due_at(1)) == 1
    free = BoardClock(seed=7, index=3, episode=2)
    free.begin(0.0, 10.0)
    free.heard(heard)
    assert free.due_at(0) == own
    # the batched clocks: board 1 hears board 0 (the earliest), board 2 hears board 1 only
    clocks = BatchedClocks(1, 3, 0, 0, clocks=[(0.0, 0.5), (0.0, 0.2), (0.0, 0.9)], sync=0.7)
    hears = np.array([[[False, False, False], [True, False, False], [False, True, False]]])
    order = clocks.start_in_phase(hears)
    assert clocks.due(0).tolist() == [[50.0, 20.0, 20.0]] and order.tolist() == [[2, 0, 1]]


def test_free_run_settings_are_checked():
    model = "unused"
    spec = RunSpec(n=4, templates=[builtin(SHAPE, 4)], model=model, mode="free")
    assert spec.layer_timeout_ms == 25  # a quarter tick: two layers and the compute fit 100 ms
    with pytest.raises(RunSpecError, match="own clock"):
        RunSpec(n=4, templates=[builtin(SHAPE, 4)], model=model, mode="free", radio=RadioConfig(phase=True))
    with pytest.raises(RunSpecError, match="mode"):
        RunSpec(n=4, templates=[builtin(SHAPE, 4)], model=model, mode="free-ish")


def test_clock_free_on_the_command_line():
    from argparse import ArgumentParser

    from swarmform.runtime.commands import _mode, add_run_arguments
    from swarmform.spec.errors import InputError

    p = ArgumentParser()
    add_run_arguments(p)
    base = ["--boards", "4", "--model", "m"]
    assert _mode(p.parse_args(base + ["--clock", "free"])) == "free"
    assert _mode(p.parse_args(base)) == "lockstep"
    assert _mode(p.parse_args(base + ["--mode", "realtime"])) == "realtime"
    with pytest.raises(InputError, match="drop --mode"):
        _mode(p.parse_args(base + ["--clock", "free", "--mode", "lockstep"]))


# ---- runs ---------------------------------------------------------------------------------------------
def test_a_free_run_completes_with_every_board_on_its_own_clock(f32):
    from swarmform.runtime.commands import summary

    n = 4
    spec = _spec(f32, n)
    rr = run(spec)
    ep = rr.episodes[0]
    line = summary(spec, rr)
    print("\n" + line)
    assert rr.ticks == spec.horizon and ep["ticks"] == spec.horizon and ep["died"] == []  # world steps
    assert ep["slots_ok"] is True
    assert ep["rejected"] == {} and ep["errors"] == 0, ep["rejected"]  # no ORDER: messages are cached
    assert set(ep["actions"]) == set(range(n)) and all(a > 0 for a in ep["actions"].values()), ep["actions"]
    assert ep["delivered"] > 0 and ep["lost"] == 0 and ep["late"] == 0
    clocks = ep["clocks"]
    assert sorted(clocks) == list(range(n))
    drifts = [clocks[i]["drift"] for i in range(n)]
    assert all(-0.02 <= d <= 0.02 for d in drifts) and len(set(drifts)) == n
    for i in range(n):  # the crystal counted every tick it ran (and any a late wake-up skipped)
        c = clocks[i]
        assert c["rate_hz"] == pytest.approx(10.0 * (1 + c["drift"]))
        assert ep["board_ticks"][i] == c["ticks_run"] > 0
        assert c["ticks_counted"] == c["ticks_run"] + c["skipped"] + c["unsensed"]
    start = EpisodeServer(builtin(SHAPE, n), spec.seed, 0, spec.horizon).positions()
    assert float(np.abs(rr.results[0].finals[0] - start).max()) > 1e-3  # the ACTIONs were applied
    assert "free clocks" in line and "world steps" in line and "board clocks drift" in line


def _spread_seed(n: int, drift: float) -> int:
    """A seed whose crystals put the fastest and the slowest board at least `drift` apart."""
    for seed in range(100):
        d = [BoardClock(seed, i, 0, drift).drift for i in range(n)]
        if max(d) - min(d) >= drift:
            return seed
    raise AssertionError("no seed spreads the clocks")


def test_a_fast_crystal_runs_more_ticks_than_a_slow_one(f32):
    """Crystals of +-25 % over 40 world steps (the default +-2 % would take minutes to show), the
    phase lock off (it would keep the team on one rate)."""
    n, drift = 3, 0.25
    spec = _spec(f32, n, horizon=40, drift=drift, seed=_spread_seed(n, drift), clock_sync=0.0)
    ep = run(spec).episodes[0]
    clocks = ep["clocks"]
    fast = max(range(n), key=lambda i: clocks[i]["drift"])
    slow = min(range(n), key=lambda i: clocks[i]["drift"])
    print(f"\nclocks {clocks}")
    assert clocks[fast]["drift"] - clocks[slow]["drift"] >= drift
    # the crystal's own count: time-based, so a loaded machine skips ticks but never changes it
    assert clocks[fast]["ticks_counted"] > clocks[slow]["ticks_counted"], clocks
    assert ep["rejected"] == {}, ep["rejected"]


def test_a_free_run_with_loss_and_latency_counts_them(f32):
    spec = _spec(f32, 4, radio=RadioConfig(loss=0.2, latency=1, jitter=1))
    ep = run(spec).episodes[0]
    assert ep["ticks"] == spec.horizon
    assert ep["lost"] > 0 and ep["late"] > 0, ep
    assert ep["delivered"] == 0  # latency 1: every delivery waits a period at least
    assert ep["rejected"] == {}, ep["rejected"]  # late messages are used or ignored, never refused
    assert all(a > 0 for a in ep["actions"].values())
