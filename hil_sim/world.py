"""The batched world: E episodes x N robots stepping in lockstep.

This is the one simulator of the project: the trainer rolls it out, the benchmark scores it, and the
runtime's world server steps it for boards.  It holds physical state and what each robot may know
of itself (z_i, slot rho_i, the shape's distance matrix); policies read it only through `sense()`
and the per-robot fields documented below.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from swarmform.spec.world import DEFAULT, SensorNoise, WorldConfig

from .physics import contacts, pair_distances, pair_index, push_apart_fast, unicycle
from .radio import BatchedRadio, RadioConfig
from .sensing import Sensing, sense
from .start import EpisodeStart, sample_batch
from .templates import Template


@dataclass(frozen=True)
class ShapeCommand:
    """A formation switch as the world hands it to the team: at tick `tick` the entry robot gets the
    new shape's SHAPE frames (as from a serial console) naming the label `at` the team holds it
    from.  The boards' flood (trainer/shape_flood.py, firmware/core/shape.c) does the rest."""

    tick: int
    epoch: int  # 1 for the first switch of the episode, then 2, ...
    points: torch.Tensor  # (E, N, 2) the new shape's points by slot, metres
    at: int
    entry: int = 0


class World:
    def __init__(self, n: int, cfg: WorldConfig = DEFAULT, noise: SensorNoise | None = None,
                 device: str | torch.device = "cpu", dtype: torch.dtype = torch.float64,
                 radio: RadioConfig | None = None):
        if n < 3:
            raise ValueError(f"team size N={n}: the world needs N >= 3")
        self.n, self.cfg, self.noise, self.radio_cfg = n, cfg, noise, radio
        self.device, self.dtype = torch.device(device), dtype
        self._pi, self._pj = pair_index(n, self.device)
        self.episodes = 0

    # ---- episodes -------------------------------------------------------------------------------
    def reset(self, templates: Template | Sequence[Template], seed: int, episodes: int,
              first_episode: int = 0, radio: RadioConfig | Sequence[RadioConfig] | None = None) -> None:
        """Episodes first_episode.. of `seed` (see hil_sim.start); one template, or one per episode.

        radio: one RadioConfig, or one per episode (default: the world's); None: every message
        arrives in the tick it is sent (message_ages() is then not available)."""
        self.load(sample_batch(self.n, seed, episodes, self.cfg, first_episode), templates,
                  noise_seed=seed * 1_000_003 + first_episode)
        radio = self.radio_cfg if radio is None else radio
        if radio is not None:
            cfgs = [radio] * episodes if isinstance(radio, RadioConfig) else list(radio)
            if len(cfgs) != episodes:
                raise ValueError(f"{len(cfgs)} radio configs for {episodes} episodes")
            self.radio = BatchedRadio(cfgs, self.n, seed, first_episode, self.cfg.r_comm)

    def load(self, start: EpisodeStart, templates: Template | Sequence[Template],
             noise_seed: int = 0) -> None:
        """Start from given positions, headings and latents (stacked over episodes)."""
        e = start.pos.shape[0]
        if isinstance(templates, Template):
            templates = [templates] * e
        if len(templates) != e:
            raise ValueError(f"{len(templates)} templates for {e} episodes")
        self.episodes = e
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=self.dtype, device=self.device)  # noqa: E731
        self.pos = t(start.pos)
        self.start_pos = np.asarray(start.pos)  # where the boards' handshake ran (trainer/handshake.py)
        self.heading = t(start.heading)
        self.z = t(start.z)
        self.slot = torch.as_tensor(np.asarray(start.slot), dtype=torch.long, device=self.device)
        self._set_shape(templates)
        #: the formation switches commanded this episode (command_shape), for the boards' flood;
        #: shape_epoch counts them
        self.shape_commands: list[ShapeCommand] = []
        self.shape_epoch = 0
        self._scored_from: dict[int, list[Template]] = {}  # tick -> the shapes scored from then
        self.set_slots(self.slot)
        self.vel = torch.zeros_like(self.pos)  # world-frame displacement of the last step / dt
        self.last_action = torch.zeros_like(self.pos)
        self.contact = torch.zeros(e, len(self._pi), dtype=torch.bool, device=self.device)
        self.onset_pairs = self.contact.clone()
        self.collisions = torch.zeros(e, dtype=torch.long, device=self.device)
        self.t = 0
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(noise_seed)
        self._sensed: Sensing | None = None
        self.radio: BatchedRadio | None = None
        self._ages: tuple[torch.Tensor, torch.Tensor] | None = None
        #: what the robots' own programs keep between ticks (trainer.placement's estimates and
        #: handshakes), by name; emptied at every episode start.  The world never reads it.
        self.robot_state: dict = {}

    def _set_shape(self, templates: Sequence[Template]) -> None:
        for tp in templates:
            if tp.n != self.n:
                raise ValueError(f"shape {tp.name!r} has {tp.n} points but the team has N={self.n}")
        self.templates = list(templates)
        #: (E, N, N) template distances indexed by slot: the shape as the robots know it
        self.d_slot = torch.stack([torch.as_tensor(tp.distances, dtype=self.dtype, device=self.device)
                                   for tp in templates])

    def command_shape(self, templates: Template | Sequence[Template], at: int,
                      entry: int = 0) -> ShapeCommand:
        """A formation switch, commanded now: the entry robot gets the new shape (one per episode)
        and the label `at` (>= this tick) from which the team holds it.  Which tick each board
        switches at is the boards' flood's business (trainer/placement.py reads it); the world only
        scores the new shape from `at` on (templates, d_slot)."""
        if isinstance(templates, Template):
            templates = [templates] * self.episodes
        if len(templates) != self.episodes:
            raise ValueError(f"{len(templates)} templates for {self.episodes} episodes")
        for tp in templates:
            if tp.n != self.n:
                raise ValueError(f"shape {tp.name!r} has {tp.n} points but the team has N={self.n}")
        if at < self.t or not 0 <= entry < self.n:
            raise ValueError(f"shape command at tick {self.t}: switch label {at} is past, or entry robot "
                             f"{entry} is not one of N={self.n}")
        self.shape_epoch += 1
        points = torch.stack([torch.as_tensor(tp.points, dtype=self.dtype) for tp in templates])
        cmd = ShapeCommand(self.t, self.shape_epoch, points, at, entry)
        self.shape_commands.append(cmd)
        self._scored_from[at] = list(templates)
        self._score_due()
        return cmd

    def score_shape(self, templates: Template | Sequence[Template]) -> None:
        """From this tick the world scores `templates` (its own knowledge: the boards learn of a
        switch only from the SHAPE frames of a command)."""
        if isinstance(templates, Template):
            templates = [templates] * self.episodes
        if len(templates) != self.episodes:
            raise ValueError(f"{len(templates)} templates for {self.episodes} episodes")
        self._set_shape(templates)
        self.set_slots(self.slot)

    def _score_due(self) -> None:
        templates = self._scored_from.pop(self.t, None)
        if templates is not None:
            self.score_shape(templates)

    def set_slots(self, slot: torch.Tensor) -> None:
        """The slots the robots hold now (they may trade them: trainer.placement), and d_pair with them."""
        self.slot = torch.as_tensor(slot, dtype=torch.long, device=self.device)
        #: (E, N, N) desired distance between robots i and j: D[rho_i, rho_j]
        self.d_pair = torch.gather(
            torch.gather(self.d_slot, 1, self.slot[:, :, None].expand(-1, -1, self.n)),
            2, self.slot[:, None, :].expand(-1, self.n, -1))

    # ---- one tick -------------------------------------------------------------------------------
    def sense(self) -> Sensing:
        """What every robot measures now (cached until the next step, so noise is drawn once)."""
        if self._sensed is None:
            self._sensed = sense(self.pos, self.heading, self.cfg, self.noise, self._gen)
        return self._sensed

    def message_ages(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(age0, age1) (E, N, N) [receiver i, sender j]: how many ticks old the newest layer-0 and
        layer-1 message of j is that i holds now (hil_sim.radio; huge where i holds none).  The radio
        routes this tick's broadcasts once, on the first call of the tick (or at step)."""
        if self.radio is None:
            raise ValueError("this world has no radio: reset it with radio=RadioConfig(...)")
        if self._ages is None:
            self._ages = self.radio.ages(self.t, self.positions())
        return self._ages

    def step(self, action: torch.Tensor) -> torch.Tensor:
        """Apply (E, N, 2) actions (u, w); return contact onsets of this step per episode."""
        if self.radio is not None:
            self.message_ages()  # the radio routes every tick, whether a policy asked or not
        action = torch.as_tensor(action, dtype=self.dtype, device=self.device)
        if action.shape != self.pos.shape:
            raise ValueError(f"action shape {tuple(action.shape)}, expected {tuple(self.pos.shape)}")
        if not bool(torch.isfinite(action).all()):
            bad = torch.nonzero(~torch.isfinite(action))[0].tolist()
            raise ValueError(f"non-finite action at [episode, robot, component] = {bad}, t={self.t}")
        old = self.pos
        moved, self.heading = unicycle(self.pos, self.heading, action, self.cfg)
        pre = pair_distances(moved, self._pi, self._pj)
        touching = contacts(pre, self.cfg)
        self.onset_pairs = touching & ~self.contact  # (E, P) pairs that touched this step
        onsets = self.onset_pairs.sum(1)
        self.contact = touching
        self.collisions += onsets
        self.pos = push_apart_fast(moved, self.cfg, pre_dist=pre)
        self.vel = (self.pos - old) / self.cfg.dt
        self.last_action = action.clamp(-1.0, 1.0)
        self.t += 1
        self._sensed = None
        self._ages = None
        self._score_due()
        return onsets

    # ---- read-outs ------------------------------------------------------------------------------
    def robot_onsets(self) -> torch.Tensor:
        """(E, N) contact onsets of the last step that robot i took part in."""
        per = torch.zeros(self.episodes, self.n, dtype=torch.long, device=self.device)
        on = self.onset_pairs.long()
        per.index_add_(1, self._pi, on)
        per.index_add_(1, self._pj, on)
        return per

    def positions(self) -> np.ndarray:
        return self.pos.detach().cpu().numpy().astype(np.float64)
