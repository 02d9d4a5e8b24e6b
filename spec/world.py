"""The world constants of docs/BENCHMARK.md, in one place.

Everything downstream (trainer, runtime, firmware generators) reads these values from here;
nobody types 0.045 or 0.180 again.  Units: metres, seconds, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .limits import LATENT_DIM


@dataclass(frozen=True)
class WorldConfig:
    dt: float = 0.1  # control period
    v_max: float = 0.05  # top speed: at most v_max * dt = 5 mm per step
    dtheta_max: float = math.pi / 6  # heading change per step at |w| = 1
    robot_radius: float = 0.015  # body disc; contact below 2 * radius
    r_comm: float = 0.180  # j is a neighbour of i when ||p_i - p_j|| < r_comm
    d: float = 0.045  # nominal spacing of every template
    start_min_gap: float = 0.040  # start sampler: minimum distance to robots already placed
    start_side_factor: float = 1.6  # start square side = factor * d * sqrt(N)
    latent_dim: int = LATENT_DIM  # z_i ~ Normal(0, I_latent_dim); slot = rank of z_i[0]

    @property
    def contact_dist(self) -> float:
        return 2.0 * self.robot_radius

    @property
    def step_len(self) -> float:
        return self.v_max * self.dt

    def start_side(self, n: int) -> float:
        return self.start_side_factor * self.d * math.sqrt(n)


DEFAULT = WorldConfig()


@dataclass(frozen=True)
class SensorNoise:
    """Gaussian noise on what a robot measures of a neighbour (off by default).

    range_std in metres, bearing_std and heading_std in radians.  Membership of the neighbour set
    is physical (the radio reaches or it does not) and is never noisy.
    """

    range_std: float = 0.0
    bearing_std: float = 0.0
    heading_std: float = 0.0

    @property
    def enabled(self) -> bool:
        return self.range_std > 0 or self.bearing_std > 0 or self.heading_std > 0


LARGE_TEAM = 100  # BENCHMARK.md's "Large teams" from here on: horizon 900, 2 seeds x 16 episodes


def horizon_for(n: int) -> int:
    """Benchmark horizon: 300 steps for N <= 10, 600 for larger teams, 900 for large teams."""
    return 300 if n <= 10 else 600 if n < LARGE_TEAM else 900


def seeds_for(n: int) -> int:
    """Benchmark seeds per shape: 5, or 2 for large teams."""
    return 5 if n < LARGE_TEAM else 2


def episodes_for(n: int) -> int:
    """Benchmark parallel episodes per seed: 64 (N <= 21) or 16 (N >= 28)."""
    return 64 if n <= 21 else 16
