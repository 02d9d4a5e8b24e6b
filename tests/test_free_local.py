"""The free-running team in emulated time (runtime/free_local.py) and the world's substeps.

Every board ticks on its own virtual crystal and the world steps on its own virtual clock, one
event queue ordering both, so a run is a function of its seeds: it replays bit for bit, and with
every crystal at drift 0 and phase 0 (every board ticking on the world's step) it is the lockstep
team (runtime/local.py) bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from swarmform.hil_sim.radio import CLEAN, RadioConfig
from swarmform.hil_sim.server import EpisodeServer
from swarmform.hil_sim.templates import builtin
from swarmform.runtime.engine import open_engine
from swarmform.runtime.free_local import run_free_local
from swarmform.runtime.local import run_local

N, TICKS = 10, 40


@pytest.fixture(scope="module")
def int8(n10_export):
    from tools import require

    require("gcc")
    return n10_export("int8")


def _free(export, substeps=1, radio=CLEAN, **kw):
    server = EpisodeServer(builtin("hexagonal", N), 0, 1, TICKS, radio=radio, substeps=substeps)
    engines = [open_engine("native", export, i, 25) for i in range(N)]
    return run_free_local(server, engines, **kw)


def test_a_free_run_in_emulated_time_replays_exactly(int8):
    (a, sa), (b, sb) = (_free(int8, substeps=4, radio=RadioConfig(loss=0.2, jitter=1)) for _ in range(2))
    assert np.array_equal(a.final, b.final) and a.collisions == b.collisions
    assert [r["pos"] for r in a.log] == [r["pos"] for r in b.log]
    assert sa["actions"] == sb["actions"] and sa["lost"] == sb["lost"] > 0
    assert len(a.log) == TICKS and a.ticks == TICKS
    drifts = [c["drift"] for c in sa["clocks"]]
    assert len(set(drifts)) == N and max(map(abs, drifts)) <= 0.02  # every board its own crystal
    # a crystal off nominal ticks more or fewer times than the world steps
    fast, slow = int(np.argmax(drifts)), int(np.argmin(drifts))
    assert sa["ticks"][fast] >= sa["ticks"][slow]


def test_boards_on_the_worlds_step_are_the_lockstep_team(int8):
    """Drift 0, phase 0, one physics step a tick: every board senses the step's sensing at the
    instant it is published and its ACTION lands before the next step, as in lockstep."""
    res, st = _free(int8, clocks=[(0.0, 0.0)] * N)
    server = EpisodeServer(builtin("hexagonal", N), 0, 1, TICKS)
    want, _ = run_local(server, [open_engine("native", int8, i, 5000) for i in range(N)])
    assert np.array_equal(res.final, want.final)
    assert st["abandoned"] == 0 and st["steps_without_action"] == 0 and st["steps_with_two"] == 0


def test_the_worlds_substeps_divide_a_tick():
    """A tick of S physics steps of dt / S: straight runs land where one step lands (no contact in
    reach), turns add up to the tick's turn, and the episode still lasts `horizon` ticks."""
    one = EpisodeServer(builtin("circular", N), 3, 0, 5)
    four = EpisodeServer(builtin("circular", N), 3, 0, 5, substeps=4)
    act = np.tile([1.0, 0.0], (N, 1))
    one.step(act)
    for _ in range(4):
        assert four.tick == 0
        four.step(act)
    assert four.tick == 1 and np.allclose(four.positions(), one.positions(), rtol=0, atol=1e-15)
    turn = np.tile([0.0, 0.5], (N, 1))
    one.step(turn)
    for _ in range(4):
        four.step(turn)
    assert np.allclose(four.headings(), one.headings(), rtol=0, atol=1e-12)
    while not four.done:
        four.step(turn)
    assert four.tick == 5 and four.result().ticks == 5
    with pytest.raises(ValueError, match="substeps 0"):
        EpisodeServer(builtin("circular", N), 3, 0, 5, substeps=0)


def test_the_phase_lock_pulls_the_boards_ticks_together(int8):
    """Random phases and crystals: with the boards' phase lock (BoardClock sync, the default) their
    ticks end within a few hundredths of a period of each other; without it they stay spread."""
    _, locked = _free(int8, substeps=4)
    _, free = _free(int8, substeps=4, sync=0.0)
    spread = (locked["phase_spread"], free["phase_spread"])
    assert spread[0] < 0.05 < 0.3 < spread[1], spread
    assert all(c["sync"] == 0.7 for c in locked["clocks"])
    assert all(c["shift_periods"] == 0 for c in free["clocks"])


def test_phase_spread_is_the_narrowest_arc():
    from swarmform.runtime.free_local import phase_spread

    assert phase_spread([0.0, 10.0, 20.0], 100.0) == pytest.approx(0.2)
    assert phase_spread([95.0, 105.0, 3.0], 100.0) == pytest.approx(0.1)  # across the period's end


def test_free_team_rows_score_every_shape_as_the_benchmark(int8):
    from swarmform.hil_sim.scoring import METRICS
    from swarmform.runtime.free_local import free_team_rows

    tps = [builtin("hexagonal", N), builtin("circular", N)]
    rows = free_team_rows(int8, N, tps, episodes=1, horizon=20, substeps=2)
    assert [name for name, _ in rows] == ["hexagonal", "circular"]
    for _, m in rows:
        assert set(METRICS) <= set(m) and m["match_d_max"] == m["match_d"]  # one episode
        assert 0.0 <= m["succ@0.25d"] <= 1.0 and m["coll_per_n"] >= 0.0


def _lone_board_axes(export, flags: int, timeout: int = 30, period: int = 104, ticks: int = 8):
    """Board 0 of a team of 2 senses robot 1 beside it every `period` ms, and robot 1 never speaks:
    each layer 0 waits out its deadline, so the ACTION goes out `timeout` ms into the period.  The
    placement's axis angle (from its layer-0 messages) and the ACTION's w, per tick."""
    from swarmform.spec import protocol as P

    eng = open_engine("native", export, 0, timeout)
    eng.feed(P.encode("EPISODE", {"team_size": 2, "id": 0, "z": [0.1, -0.2, 0.3, 0.4], "q": [0.0, 0.0],
                                  "flags": flags}), 0)
    axes, turns = [], []
    for m in range(ticks):
        sense = P.encode("SENSE", {"tick": m, "vel_body": [0.0, 0.0],
                                   "nbr": [{"id": 1, "rel_pos": [0.1, 0.05], "rel_heading": 0.4}]})
        out = eng.feed(sense, period * m) + eng.poll(period * m + timeout)
        for w in out:
            name, v = P.decode(w)
            if name == "NEIGHBOUR_MSG" and v["layer"] == 0:
                o = P.decode_message(0, bytes(v["payload"]))["placement"][2:]
                axes.append(np.arctan2(o[1], o[0]))
            elif name == "ACTION":
                turns.append(v["w"])
    assert len(axes) == len(turns) == ticks
    return np.asarray(axes), np.asarray(turns)


def test_a_free_boards_odometry_counts_each_turn_for_the_time_it_held(int8):
    """In lockstep the last ACTION's turn counts for one world step; with EPISODE_FREE the one
    before it counts until the last went out (30 ms into a 104 ms period), the last after, over the
    104 ms the board's clock measured (1.04 world steps)."""
    from swarmform.spec import protocol as P
    from swarmform.spec.world import DEFAULT

    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    for flags, before, span in ((0, 0.0, 1.0), (P.EPISODE_FREE, 30 / 104, 1.04)):
        axes, w = _lone_board_axes(int8, flags)
        assert np.abs(w[:-1]).max() > 0.05  # it turns: the two blends differ
        prev = np.concatenate([[0.0], w[:-2]])  # the ACTION before the last, 0 before the first
        want = -(before * prev + (1 - before) * w[:-1]) * DEFAULT.dtheta_max * span
        assert np.allclose(wrap(np.diff(axes)), want, rtol=0, atol=2e-5), flags
