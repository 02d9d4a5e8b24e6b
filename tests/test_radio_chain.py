"""The whole chain over a faulty radio: boards running firmware/core/board.c (message cache, ages)
on the runtime's per-broadcast radio equal the batched actor on the batched radio, same seeds.

This is the claim `swarmform robustness` rests on: its batched rows are what a lockstep team of
boards does under the same loss, latency, jitter and clock phases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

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


def _batched(model, shape, cfg: RadioConfig, ticks: int) -> np.ndarray:
    actor, _ = load_model(model)
    world = World(N, radio=cfg)
    world.reset(shape, seed=0, episodes=1)
    policy = ActorPolicy(actor)
    policy.reset(world)
    with torch.no_grad():
        for _ in range(ticks):
            world.step(policy.act(world))
    return world.positions()[0]


@pytest.mark.parametrize("cfg", [RadioConfig(loss=0.2, latency=1), RadioConfig(jitter=2, loss=0.1),
                                 RadioConfig(phase=True, loss=0.2)],
                         ids=["loss+latency", "jitter+loss", "phase+loss"])
def test_boards_on_the_runtime_radio_equal_the_batched_radio(n10_export, cfg):
    """torch boards (board.c with the actor's stages in Python, float32 wire) in the in-process
    lockstep team vs the batched actor in float64 features: positions within 2e-5 after 30 ticks.
    The two differ by float rounding only (the boards' frame in float32 too), which contacts
    amplify (measured on the contract-v3 n10 with phase + loss: 1e-8 at tick 10, 3.1e-7 at 30,
    1.7e-5 at 35, 3.1e-4 at 40); one message used differently, or at another age, or one slot traded
    differently, moves a robot by 1e-4 or more at once."""
    from tools import require

    require("gcc")
    model = n10_export("f32") / "model.pt"
    shape = builtin("hexagonal", N)
    engines = [open_engine("torch", model, i, 5000) for i in range(N)]
    try:
        result, stats = run_local(EpisodeServer(shape, 0, 0, TICKS, radio=cfg), engines, safety=False)
    finally:
        for eng in engines:
            if hasattr(eng, "close"):
                eng.close()
    assert stats["slots_ok"]
    assert stats["late"] > 0 or cfg.loss > 0  # the radio did get in the way
    assert stats["errors"] == 0  # no board answered a late, early or repeated message with ERROR
    want = _batched(model, shape, cfg, TICKS)
    assert np.abs(result.final - want).max() < 2e-5


def test_a_late_radio_forms_the_shape_with_or_without_the_policys_cache(n10_export):
    """One tick of latency.  Contract v2's policy formed nothing when its layers refused messages
    older than their own tick (every robot alone); under v3 the shape comes through the frame,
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
