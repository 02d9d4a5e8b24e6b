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

from dataclasses import dataclass, field, replace

import numpy as np
import torch

from swarmform.spec.limits import SENSE_MAX
from swarmform.spec.link_timing import FREE_SUBSTEPS  # noqa: F401  (free-running runs take it here)
from swarmform.spec.world import DEFAULT, SensorNoise, WorldConfig

from .radio import CLEAN, Radio, RadioConfig  # noqa: F401  (the runtime imports RadioConfig here)
from .scoring import EpisodeScore, score_episode
from .sensing import body_velocity, nearest_first
from .start import sample_batch
from .templates import Template
from .world import World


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
                 radio: RadioConfig = CLEAN, substeps: int = 1):
        """substeps: physics steps per control period (free-running time, runtime/free_local.py):
        the world moves in steps of dt / substeps, each robot's action held from the step it lands
        in, so a board on its own clock senses the world as it is at its own tick.  1: the
        benchmark's world, one step a tick."""
        if substeps < 1:
            raise ValueError(f"substeps {substeps}: the world takes at least one step a tick")
        self.template, self.seed, self.episode, self.horizon = template, seed, episode, horizon
        self.n, self.substeps = template.n, substeps
        fine = cfg if substeps == 1 else replace(cfg, dt=cfg.dt / substeps,
                                                 dtheta_max=cfg.dtheta_max / substeps)
        self.world = World(self.n, fine, noise)
        self.world.load(sample_batch(self.n, seed, 1, cfg, first_episode=episode), template,
                        noise_seed=seed * 1_000_003 + episode)
        # Collisions are counted per tick, as the benchmark's world does with one step a tick: a
        # pair touching at any step of a tick, after a tick in which it never touched, is one onset.
        self._touched = self._touched_before = None
        self.tick_onsets = 0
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

    def shape_points(self) -> np.ndarray:
        """(N, 2) the shape's points by slot, metres: what the SHAPE frames a team is given say."""
        return np.asarray(self.template.points, dtype=np.float64)

    def switch_shape(self, template: Template) -> None:
        """From this tick on the episode scores `template` (a formation switch).  The boards learn
        of it only from the SHAPE frames of the command (runtime/switching.py), never from here."""
        if template.n != self.n:
            raise ValueError(f"shape {template.name!r} has {template.n} points but the team has N={self.n}")
        self.template = template
        self.world.score_shape(template)

    # ---- one tick -------------------------------------------------------------------------------
    @property
    def tick(self) -> int:
        """Control periods the world has stepped (its physics steps // substeps)."""
        return self.world.t // self.substeps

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
        """Apply (N, 2) actions for one physics step (a tick, or 1/substeps of one); returns its
        contact onsets.  The radio moves on with the robots."""
        self.action = np.asarray(action, dtype=np.float64).reshape(self.n, 2)
        onsets = int(self.world.step(torch.as_tensor(self.action[None]))[0])
        if self.substeps > 1:
            now = self.world.contact[0]
            self._touched = now.clone() if self._touched is None else self._touched | now
            if self.world.t % self.substeps == 0:
                before = self._touched_before
                self.tick_onsets += int((self._touched if before is None else self._touched & ~before).sum())
                self._touched_before, self._touched = self._touched, None
        self.radio.begin(self.tick, self.positions())
        return onsets

    @property
    def done(self) -> bool:
        return self.world.t >= self.horizon * self.substeps

    def result(self, misses: int = 0, log: list[dict] | None = None) -> EpisodeResult:
        final = self.positions()
        collisions = int(self.world.collisions[0]) if self.substeps == 1 else self.tick_onsets
        return EpisodeResult(final, collisions,
                             score_episode(final, self.template.points, self.world.cfg.d),
                             self.tick, misses, log or [])
