"""The world server's episode: one episode of the shared world, stepped for boards, and its radio.

The runtime (runtime/world.py) serves this over Zenoh and encodes what it hands out as wire frames;
everything that decides what a robot senses, which broadcast reaches whom, and how the episode
scores is here, next to the world the trainer uses, so there is one world.

Episode `episode` of `seed` is the same episode as `swarmform eval`'s (hil_sim.start): a run of the
runtime with seed s and episodes 0..K-1 replays the first K episodes of eval's seed s.

Robots are named two ways.  The *index* i (0..N-1) is the robot's place in the world's arrays and
the board's name on Zenoh.  The *slot* rho_i is the robot's role in the shape; on the wire a robot
is named by its slot (firmware/PROTOCOL.md), so SENSE lists neighbours by slot, and the world maps
indices to the slots the boards claimed in the slot handshake.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from .config import DEFAULT, SensorNoise, WorldConfig
from .limits import SENSE_MAX
from .scoring import EpisodeScore, score_episode
from .sensing import body_velocity, nearest_first
from .start import sample_batch
from .templates import Template
from .world import World


@dataclass(frozen=True)
class RadioConfig:
    """Loss probability per (message, receiver); latency in ticks plus a uniform jitter in 0..jitter."""

    loss: float = 0.0
    latency: int = 0
    jitter: int = 0

    def __post_init__(self):
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"radio loss {self.loss} is not a probability in [0, 1]")
        if self.latency < 0 or self.jitter < 0:
            raise ValueError(f"radio latency {self.latency} and jitter {self.jitter} must be >= 0 ticks")


class Radio:
    """Who hears a broadcast: receivers inside r_comm of the sender at this tick, minus losses.

    The draws of a tick come from SeedSequence([seed, episode, tick]) for the whole (layer, sender,
    receiver) table at once, so they do not depend on the order in which messages arrive: with the
    same seeds a lockstep run loses the same messages every time.  Rounds of the slot handshake are
    drawn the same way under tick -1 - round.
    """

    LAYERS = 3  # layer 0, layer 1, slot handshake

    def __init__(self, cfg: RadioConfig, n: int, seed: int, episode: int, r_comm: float):
        self.cfg, self.n, self.seed, self.episode, self.r_comm = cfg, n, seed, episode, r_comm
        self.in_range = np.zeros((n, n), dtype=bool)
        self.tick = 0
        self._draws: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def begin(self, tick: int, pos: np.ndarray) -> None:
        """The radio at `tick` with robots at `pos` (N, 2) (true positions: noise is a sensor's)."""
        diff = pos[None, :, :] - pos[:, None, :]
        self.in_range = ((diff**2).sum(-1) < self.r_comm**2) & ~np.eye(self.n, dtype=bool)
        self.tick = tick
        if tick >= 0:  # handshake draws (ticks < 0) live until the episode's first tick
            self._draws.clear()

    def _draw(self, tick: int) -> tuple[np.ndarray, np.ndarray]:
        if tick not in self._draws:
            rng = np.random.default_rng([self.seed, self.episode, tick + (1 << 20)])  # tick may be < 0
            shape = (self.LAYERS, self.n, self.n)
            lost = rng.random(shape) < self.cfg.loss if self.cfg.loss > 0 else np.zeros(shape, bool)
            jit = rng.integers(0, self.cfg.jitter + 1, shape) if self.cfg.jitter else 0
            self._draws[tick] = (lost, self.cfg.latency + np.zeros(shape, dtype=np.int64) + jit)
        return self._draws[tick]

    def route(self, sender: int, layer: int, tick: int | None = None) -> list[tuple[int, int]]:
        """(receiver index, delay in ticks) for every robot that hears `sender`'s broadcast of
        `layer` (2: the handshake, whose round r draws as tick -1 - r) sent at `tick`."""
        lost, delay = self._draw(self.tick if tick is None else tick)
        hear = self.in_range[sender] & ~lost[layer, sender]
        return [(int(j), int(delay[layer, sender, j])) for j in np.flatnonzero(hear)]


@dataclass
class Sensed:
    """What robot i's sensors report at one tick (ids are indices; the runtime maps them to slots)."""

    vel_body: np.ndarray  # (2,)
    ids: list[int]  # neighbour indices, nearest first, at most SENSE_MAX
    rel_pos: np.ndarray  # (k, 2) body frame
    rel_heading: np.ndarray  # (k,)


@dataclass
class EpisodeResult:
    final: np.ndarray  # (N, 2)
    collisions: int
    score: EpisodeScore
    ticks: int
    misses: int = 0  # actions that were not in by the deadline
    log: list[dict] = field(default_factory=list)


class EpisodeServer:
    """One episode of `template` for N robots: start, what each robot senses, steps, the score."""

    def __init__(self, template: Template, seed: int, episode: int, horizon: int,
                 cfg: WorldConfig = DEFAULT, noise: SensorNoise | None = None,
                 radio: RadioConfig = RadioConfig()):
        self.template, self.seed, self.episode, self.horizon = template, seed, episode, horizon
        self.n = template.n
        self.world = World(self.n, cfg, noise)
        self.world.load(sample_batch(self.n, seed, 1, cfg, first_episode=episode), template,
                        noise_seed=seed * 1_000_003 + episode)
        self.radio = Radio(radio, self.n, seed, episode, cfg.r_comm)
        self.radio.begin(0, self.positions())
        self.action = np.zeros((self.n, 2))

    # ---- what a robot is told at the start ------------------------------------------------------
    @property
    def slots(self) -> np.ndarray:
        """The rank of the latents (BENCHMARK roles): what the handshake must arrive at."""
        return self.world.slot[0].numpy().copy()

    def latent(self, i: int) -> list[float]:
        return self.world.z[0, i].tolist()

    def shape_distances(self) -> np.ndarray:
        """D[k, l] between slots: the shape as every robot knows it."""
        return self.world.d_slot[0].numpy()

    def start_neighbours(self, i: int) -> list[int]:
        """Indices robot i senses at its start position (the handshake's first audience)."""
        return [int(j) for j in np.flatnonzero(self.radio.in_range[i])]

    # ---- one tick -------------------------------------------------------------------------------
    @property
    def tick(self) -> int:
        return self.world.t

    def positions(self) -> np.ndarray:
        return self.world.positions()[0]

    def headings(self) -> np.ndarray:
        """(N,) world headings, radians (the log's; a board senses only relative headings)."""
        return self.world.heading[0].detach().cpu().numpy()

    def sense_all(self) -> list[Sensed]:
        s = self.world.sense()
        vb = body_velocity(self.world.heading, self.world.vel)[0].numpy()
        order, valid = (t.numpy() for t in nearest_first(s.mask[0], s.range[0], SENSE_MAX))
        rel_pos, rel_h = s.rel_pos[0].numpy(), s.rel_heading[0].numpy()
        out = []
        for i in range(self.n):
            ids = order[i, valid[i]]
            out.append(Sensed(vb[i], ids.tolist(), rel_pos[i, ids], rel_h[i, ids]))
        return out

    def step(self, action: np.ndarray) -> int:
        """Apply (N, 2) actions; returns this step's contact onsets.  The radio moves on with them."""
        self.action = np.asarray(action, dtype=np.float64).reshape(self.n, 2)
        onsets = int(self.world.step(torch.as_tensor(self.action[None]))[0])
        self.radio.begin(self.world.t, self.positions())
        return onsets

    @property
    def done(self) -> bool:
        return self.world.t >= self.horizon

    def result(self, misses: int = 0, log: list[dict] | None = None) -> EpisodeResult:
        final = self.positions()
        return EpisodeResult(final, int(self.world.collisions[0]),
                             score_episode(final, self.template.points, self.world.cfg.d),
                             self.world.t, misses, log or [])
