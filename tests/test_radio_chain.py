"""The whole chain over a faulty radio: boards running firmware/core/board.c (message cache, ages)
on the runtime's per-broadcast radio equal the batched actor on the batched radio, same seeds.

This is the claim `swarmform robustness` rests on: its batched rows are what a lockstep team of
boards does under the same loss, latency, jitter and clock phases."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from batched_reference import follow_batched, record_steps

from swarmform.hil_sim.radio import RadioConfig
from swarmform.hil_sim.server import EpisodeServer
from swarmform.hil_sim.templates import builtin
from swarmform.hil_sim.world import World
from swarmform.runtime.engine import open_engine
from swarmform.runtime.local import run_local
from swarmform.trainer.checkpoint import load_model
from swarmform.trainer.policy import ActorPolicy

N = 10
TICKS = 30


@pytest.mark.parametrize("cfg", [RadioConfig(loss=0.2, latency=1), RadioConfig(jitter=2, loss=0.1),
                                 RadioConfig(phase=True, loss=0.2)],
                         ids=["loss+latency", "jitter+loss", "phase+loss"])
def test_boards_on_the_runtime_radio_equal_the_batched_radio(n10_export, cfg):
    """torch boards (board.c with the actor's stages in Python, float32 wire) in the in-process
    lockstep team vs the batched actor on the batched radio, tick by tick (tests/batched_reference.py):
    the batched world stepped with the boards' actions lands on their positions bit for bit, and
    every tick's action is the float64 batched actor's, on the copies and ages the batched radio
    hands it, to within the boards' float32 rounding as the GRU carries it, (t + 1) x 64 ulps.
    Measured on an AMD EPYC (AVX2, no AVX-512), of that bound: loss+latency 0.33, jitter+loss 0.10,
    phase+loss 0.10; with ATEN_CPU_CAPABILITY=default 0.22, 0.11, 0.07.  One message used
    differently, or at another age, or one slot traded differently, moves an action by 1e-2 or more
    at once.  (Closed-loop positions, the comparison before, were held to 2e-5 after 30 ticks and
    depended on the CPU's torch kernels.)"""
    from tools import require

    require("gcc")
    model = n10_export("f32") / "model.pt"
    shape = builtin("hexagonal", N)
    engines = [open_engine("torch", model, i, 5000) for i in range(N)]
    server = EpisodeServer(shape, 0, 0, TICKS, radio=cfg)
    actions, after = record_steps(server)  # what the world applies each tick, where it lands
    try:
        result, stats = run_local(server, engines, safety=False)
    finally:
        for eng in engines:
            if hasattr(eng, "close"):
                eng.close()
    assert stats["slots_ok"]
    assert stats["late"] > 0 or cfg.loss > 0  # the radio did get in the way
    assert stats["errors"] == 0  # no board answered a late, early or repeated message with ERROR
    assert len(actions) == TICKS and np.array_equal(after[-1], result.final)
    follow_batched(model, shape, actions, after, radio=cfg)


def test_a_late_radio_forms_the_shape_with_or_without_the_policys_cache(n10_export):
    """One tick of latency.  Contract v2's policy formed nothing when its layers refused messages
    older than their own tick (every robot alone); under v3 the shape comes through the placement,
    which reads the copies the board holds whatever the policy's layers refuse, so the team forms
    the shape either way (the layers then only keep robots apart)."""
    actor, _ = load_model(n10_export("f32") / "model.pt")
    shape = builtin("hexagonal", N)
    finals = {}
    for max_age in (0, 3):
        world = World(N, radio=RadioConfig(latency=1))
        world.reset(shape, seed=0, episodes=4)
        policy = ActorPolicy(actor, max_age=max_age)
        policy.reset(world)
        with torch.no_grad():
            for _ in range(200):
                world.step(policy.act(world))
        finals[max_age] = world.positions()
    from swarmform.hil_sim.scoring import score_episode

    match = {a: np.mean([score_episode(f, shape.points).match_d for f in finals[a]]) for a in finals}
    assert match[3] < 0.25 and match[0] < 0.25
