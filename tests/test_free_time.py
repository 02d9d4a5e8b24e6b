"""The batched world in free-running time (trainer/free_time.py) against the emulated-time team of
boards (runtime/free_local.py): one model, two forms.

The boards are the firmware's board core with the actor's stages in torch float32 (the torch
engine); the batched form runs the float64 actor.  As in tests/batched_reference.py, nothing
compounds through the world: the batched world is stepped with the commands the boards' world
applied (teacher forcing), so it lands on the boards' positions bit for bit, and each round is
checked on its own:
  - every board's ACTION leaves at the instant the batched timing says (its layers' waits, deadlines
    and the phase lock's schedule, to the millisecond of the board's clock), and every SENSE comes
    in at the batched tick;
  - every ACTION is the float64 batched actor's to within the board's float32 rounding as its GRU
    carries it (batched_reference.action_bound).
The crystals are the boards' own draws (random phases, drifts up to 2 %) with the phase lock, whose
first tick takes a neighbour's (the team comes up in phase): the batched form computes a round once
its last board has sensed (trainer/free_time.py), which a team whose rounds overlap would break.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from swarmform.hil_sim.radio import RadioConfig
from swarmform.hil_sim.server import EpisodeServer
from swarmform.hil_sim.templates import builtin
from swarmform.runtime.engine import open_engine
from swarmform.runtime.free_local import run_free_local
from swarmform.spec import protocol as P
from swarmform.trainer.checkpoint import load_model
from swarmform.trainer.free_time import FreeTime, run_free

N, TICKS = 10, 40
REPO = Path(__file__).resolve().parent.parent


class _Recorded:
    """An engine whose SENSE inputs and ACTION outputs are kept with the board-clock ms they had."""

    def __init__(self, engine):
        self.engine, self.senses, self.actions = engine, [], []

    def _out(self, frames, now):
        for w in frames:
            name, v = P.decode(w)
            if name == "ACTION":
                self.actions.append((now, v["u"], v["w"]))
        return frames

    def feed(self, wire, now):
        if P.decode(wire)[0] == "SENSE":
            self.senses.append(now)
        return self._out(self.engine.feed(wire, now), now)

    def poll(self, now):
        return self._out(self.engine.poll(now), now)

    def __getattr__(self, name):
        return getattr(self.engine, name)


@pytest.mark.parametrize("shape,episode", [("hexagonal", 1), ("circular", 3)])
@pytest.mark.parametrize("loss", [0.0, 0.2], ids=["clean", "loss 0.2"])
def test_the_batched_free_world_is_the_emulated_time_team(n10_export, shape, episode, loss):
    from batched_reference import action_bound

    model = n10_export("f32") / "model.pt"
    tp, radio = builtin(shape, N), RadioConfig(loss=loss)
    server = EpisodeServer(tp, 0, episode, TICKS, radio=radio, substeps=10)
    commands, step = [], server.step

    def recorded(act):
        commands.append(np.array(act, dtype=np.float64))
        return step(act)

    server.step = recorded
    boards = [_Recorded(open_engine("torch", model, i, 25)) for i in range(N)]
    res, st = run_free_local(server, boards, safety=False)  # the crystals' own draws, phase lock on
    assert st["slots_ok"] and st["abandoned"] == 0 and (loss == 0) == (st["lost"] == 0)

    actor, _ = load_model(model)
    rounds = []

    def on_round(m, tau, c1, act):  # the batched round, and the ACTIONs the boards sent in it
        rounds.append((tau[0], c1[0], act[0].numpy().copy()))
        sent = [b.actions[m][1:] if m < len(b.actions) else act[0, i].tolist() for i, b in enumerate(boards)]
        return np.asarray(sent)[None]

    final, _, stats = run_free(actor.double(), tp, 0, 1, TICKS, radio=radio,
                               free=FreeTime(), safety=False, first_episode=episode,
                               dtype=torch.float64,
                               forced=lambda s: torch.as_tensor(commands[s][None]), on_round=on_round)
    assert np.array_equal(final[0], res.final)  # the same commands, the same world: bit for bit
    assert stats["late_landings"] == 0
    slot = server.slots  # the boards are named by slot; the batched rows by index
    worst = 0.0
    for m, (tau, c1, act) in enumerate(rounds):
        for i in range(N):
            if m >= len(boards[i].actions):
                continue  # the episode ended before this board's ACTION went out
            sensed, (sent, u, w) = boards[i].senses[m], boards[i].actions[m]
            assert sensed == int(np.floor(tau[i])) and sent == int(np.floor(c1[i])), (m, i, int(slot[i]))
            d = max(abs(u - act[i, 0]), abs(w - act[i, 1]))
            assert d <= action_bound(m), (m, i, d)
            worst = max(worst, d / action_bound(m))
    # measured on an AMD EPYC (AVX2), in action bounds: hexagonal 0.15 clean, 0.40 at loss 0.2;
    # circular 0.11 and 0.09
    assert len(rounds) >= TICKS - 1 and worst > 0.0


def test_eval_runs_the_free_running_world(capsys):
    """`swarmform eval --clock free`: the model's table with its boards on their own crystals (no
    teacher row: the teacher has no boards), and a radio the free world lacks is refused by name."""
    from swarmform.cli import main

    model = str(REPO / "models" / "n10.pt")
    argv = ["eval", "--model", model, "--clock", "free", "--shape", "hexagonal", "--seeds", "1",
            "--episodes", "2", "--horizon", "20"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "boards on free-running clocks" in out and "model" in out and "placement" not in out
    assert main([*argv, "--latency", "1"]) == 2
    assert "no radio latency" in capsys.readouterr().err
