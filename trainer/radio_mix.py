"""The radios a robust training run draws from: one per rollout episode, seeded by the rollout.

A quarter of the episodes get a clean radio (so fresh messages stay the common case the actor is
best at); the rest draw loss, latency, jitter and free-running clock phases independently, over a
range a little wider than the robustness table's (hil_sim.robustness), so no row is at the edge of
what training saw.  Every other rollout also senses with the table's noise.
"""

from __future__ import annotations

import numpy as np

from swarmform.hil_sim.radio import RadioConfig
from swarmform.hil_sim.robustness import NOISE
from swarmform.spec.world import SensorNoise

LOSSES = (0.0, 0.1, 0.2, 0.3, 0.4)
LATENCIES = (0, 0, 1, 1, 2)  # latency 0 and 1 twice as likely as 2
JITTERS = (0, 0, 1, 2)
P_CLEAN = 0.25
P_PHASE = 0.5


def sample_radios(episodes: int, seed: int) -> list[RadioConfig]:
    rng = np.random.default_rng([seed, 0x7AD10])
    out = []
    for _ in range(episodes):
        if rng.random() < P_CLEAN:
            out.append(RadioConfig())
            continue
        out.append(RadioConfig(loss=float(rng.choice(LOSSES)), latency=int(rng.choice(LATENCIES)),
                               jitter=int(rng.choice(JITTERS)), phase=bool(rng.random() < P_PHASE)))
    return out


def rollout_noise(iteration: int) -> SensorNoise | None:
    return NOISE if iteration % 2 == 1 else None
