"""The radio: which broadcast reaches whom, and how many ticks late, for every world of the project.

One model, two forms.  `Radio` routes one episode's broadcasts one at a time (the runtime's world
server, hil_sim/server.py); `BatchedRadio` routes E episodes' broadcasts of a whole tick at once (the
batched world the trainer and `swarmform eval` use).  Both take their draws from `draws()`, so the
same (seed, episode, tick) loses and delays the same messages in both: a lockstep run of the runtime
with a faulty radio and the batched world see the same radio.

Per tick s, layer L (0, 1; 2 is the slot handshake), sender j and receiver i inside r_comm at s:
  lost with probability `loss`; otherwise it arrives `latency` + U{0..jitter} ticks late, plus,
  with `phase`, one tick when j's clock ticks more than `window` of a period after i's (i's layer
  window has closed before j's message of the same tick comes in; see `phase_delay`).
A receiver keeps, per sender and layer, the copy with the highest sender tick that has arrived: a
copy that arrives after a newer one is out of order and changes nothing.  Its age at tick t is t
minus that copy's tick (firmware/core/board.c keeps the same cache).

A shared channel (`channel`, a preset of spec/channel.py; "ideal" is none): hil_sim/channel.py
simulates each tick's contention, collisions and windows from the draws of SeedSequence([seed,
episode, tick + 2**20, 2**22]) (each frame's backoff) and adds its losses and its late frames
(delay 1) to the ones above, identically in both forms.

Free-running clocks in the batched world.  Every robot still acts once per world step; what the
phases (and their drift, up to `drift` per tick) change is which neighbour messages are in before a
layer closes.  The runtime's `--clock free` runs the real thing (each board on its own clock).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from swarmform.spec import link_timing as _link
from swarmform.spec.channel import channel as _preset

from . import channel as _channel

LAYERS = 3  # layer 0, layer 1, slot handshake
NEVER = -(1 << 40)  # "no copy yet": its age is larger than any A_MAX
_PHASE_KEY = 1 << 21  # SeedSequence key of an episode's clock phases (ticks are keyed by tick + 2**20)
_CHANNEL_KEY = 1 << 22  # ... and of a tick's channel backoffs
#: the design point's frames (hidden 32, Q16 messages): what a channel preset puts on the air
DESIGN_WIRE_BYTES = (_link.message_wire_bytes(0), _link.message_wire_bytes(1))


@dataclass(frozen=True)
class RadioConfig:
    """Loss probability per (message, receiver); latency in ticks plus a uniform jitter in 0..jitter;
    `phase`: boards on free-running clocks (random phase, rates off by up to `drift`), whose layer
    waits `window` of a tick for neighbours; `channel`: one shared channel of that preset
    (spec/channel.py, hil_sim/channel.py) carrying frames of `wire_bytes` (layer 0, layer 1)."""

    loss: float = 0.0
    latency: int = 0
    jitter: int = 0
    phase: bool = False
    drift: float = 0.02
    window: float = 0.25
    channel: str = "ideal"
    wire_bytes: tuple[int, int] = DESIGN_WIRE_BYTES

    def __post_init__(self):
        _preset(self.channel)  # a ValueError naming the presets
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"radio loss {self.loss} is not a probability in [0, 1]")
        if self.latency < 0 or self.jitter < 0:
            raise ValueError(f"radio latency {self.latency} and jitter {self.jitter} must be >= 0 ticks")
        if not 0.0 <= self.drift < 0.5 or not 0.0 < self.window < 1.0:
            raise ValueError(f"radio drift {self.drift} must be in [0, 0.5), window {self.window} in (0, 1)")

    @property
    def ideal(self) -> bool:
        return (self.loss == 0 and self.latency == 0 and self.jitter == 0 and not self.phase
                and not self.shared)

    @property
    def shared(self) -> bool:
        """Whether a shared channel carries the frames (a preset other than "ideal")."""
        return self.channel != "ideal"

    @property
    def max_delay(self) -> int:
        return max(self.latency + self.jitter, int(self.shared)) + int(self.phase)

    def label(self) -> str:
        parts = [f"loss {self.loss:g}"] if self.loss else []
        parts += [f"latency {self.latency}"] if self.latency else []
        parts += [f"jitter 0-{self.jitter}"] if self.jitter else []
        parts += ["free clocks"] if self.phase else []
        parts += [f"channel {self.channel}"] if self.shared else []
        return " + ".join(parts) or "clean"


CLEAN = RadioConfig()


def phase_delay(cfg: RadioConfig, n: int, seed: int, episode: int, tick: int) -> np.ndarray:
    """(N, N) [sender, receiver] extra tick of the clock phases at `tick` (zeros without `phase`).

    Board k ticks at phase frac(phi_k + eps_k * tick) of the period (phi uniform, eps uniform in
    +-drift).  Receiver i's layer waits `window` after its own tick; sender j's message of the same
    tick is in time when j's phase is at most `window` after i's (a sender that ticked earlier in
    the period is in time too: its message waits in i's cache)."""
    if not cfg.phase:
        return np.zeros((n, n), dtype=np.int64)
    rng = np.random.default_rng([seed, episode, _PHASE_KEY])
    phi, eps = rng.random(n), rng.uniform(-cfg.drift, cfg.drift, n)
    ph = np.mod(phi + eps * tick, 1.0)
    return (ph[:, None] - ph[None, :] > cfg.window).astype(np.int64)


def draws(cfg: RadioConfig, n: int, seed: int, episode: int, tick: int) -> tuple[np.ndarray, np.ndarray]:
    """(lost, delay) of every (layer, sender, receiver) broadcast of `tick`, from
    SeedSequence([seed, episode, tick + 2**20]) (a board's k-th handshake transmission draws as tick
    -1 - k)."""
    rng = np.random.default_rng([seed, episode, tick + (1 << 20)])
    shape = (LAYERS, n, n)
    lost = rng.random(shape) < cfg.loss if cfg.loss > 0 else np.zeros(shape, bool)
    delay = np.full(shape, cfg.latency, dtype=np.int64)
    if cfg.jitter:
        delay += rng.integers(0, cfg.jitter + 1, shape)
    if cfg.phase and tick >= 0:
        delay[:2] += phase_delay(cfg, n, seed, episode, tick)
    return lost, delay


def channel_backoff(cfg: RadioConfig, n: int, seed: int, episode: int, tick: int) -> np.ndarray:
    """(2, N) each board's backoff slots (0..CWmin) for its layer-0 and layer-1 frames of `tick`."""
    rng = np.random.default_rng([seed, episode, tick + (1 << 20), _CHANNEL_KEY])
    return rng.integers(0, _preset(cfg.channel).cw_min + 1, (2, n))


def shared_channel(cfgs: list[RadioConfig], n: int, seed: int, episodes: list[int], tick: int,
                   pos: np.ndarray, r_comm: float, lost: list, delay: list) -> list[dict]:
    """Episodes on a shared channel (one preset and frame size each; pos (E, N, 2) true positions):
    their layer-0/1 `lost` and `delay` tables ([layer, sender, receiver]) take the channel's losses and
    late frames, in place.  Returns each episode's channel counts."""
    out: list[dict] = [{} for _ in cfgs]
    groups: dict[tuple, list[int]] = {}
    for k, cfg in enumerate(cfgs):
        if cfg.shared:
            groups.setdefault((cfg.channel, cfg.wire_bytes), []).append(k)
    for (name, wire), ks in groups.items():
        p = np.asarray(pos)[ks]
        backoff = np.stack([channel_backoff(cfgs[k], n, seed, episodes[k], tick) for k in ks])
        own = np.stack([lost[k][:2] for k in ks])
        hear, kept = in_range(p, r_comm), _channel.kept_neighbours(p, r_comm)
        res = _channel.simulate(_preset(name), backoff, hear, kept, own, wire)
        for m, k in enumerate(ks):
            lost[k][:2] |= res.lost[m]
            delay[k][:2] = np.where(res.late[m], np.maximum(delay[k][:2], 1), delay[k][:2])
            out[k] = {"busy_us": float(res.busy_us[m]), "collided": int(res.collided[m]),
                      "unsent": int(res.unsent[m]), "queue_dropped": int(res.queue_dropped[m]),
                      "late": int((res.late[m] & hear[m][None]).sum()), "ticks": 1}
    return out


def add_counts(total: dict, more: dict) -> None:
    for key, v in more.items():
        total[key] = total.get(key, 0) + v


def handshake_lost(cfg: RadioConfig, n: int, seed: int, episode: int, k: int) -> np.ndarray:
    """(N, N) [sender, receiver] bool: lost, of every board's k-th HANDSHAKE transmission (each chunk
    is one) in episode `episode` of `seed`: the draws of tick -1 - k, layer 2.  The one radio of
    the slot handshake: the runtime's world, the in-process relay and trainer/handshake.py read it."""
    if cfg.loss <= 0:
        return np.zeros((n, n), dtype=bool)
    return draws(cfg, n, seed, episode, -1 - k)[0][2]


class Radio:
    """One episode's radio, one broadcast at a time: receivers inside r_comm of the sender at this
    tick, minus losses, each with its delay.  The draws of a tick cover the whole (layer, sender,
    receiver) table at once, so they do not depend on the order in which messages arrive."""

    def __init__(self, cfg: RadioConfig, n: int, seed: int, episode: int, r_comm: float):
        self.cfg, self.n, self.seed, self.episode, self.r_comm = cfg, n, seed, episode, r_comm
        self.in_range = np.zeros((n, n), dtype=bool)
        self.pos = np.zeros((n, 2))
        self.tick = 0
        self._draws: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.channel: dict = {}  # the shared channel's counts (shared_channel), summed over ticks

    def begin(self, tick: int, pos: np.ndarray) -> None:
        """The radio at `tick` with robots at `pos` (N, 2) (true positions: noise is a sensor's)."""
        self.in_range = in_range(pos, self.r_comm)
        self.pos = np.asarray(pos, dtype=np.float64)
        # a tick's draws are kept through its substeps (hil_sim.server); handshake draws (ticks < 0)
        # live until the episode's first tick
        if tick >= 0 and tick != self.tick:
            self._draws.clear()
        self.tick = tick

    def _draw(self, tick: int) -> tuple[np.ndarray, np.ndarray]:
        if tick not in self._draws:
            lost, delay = draws(self.cfg, self.n, self.seed, self.episode, tick)
            if self.cfg.shared and tick >= 0:  # the handshake's transmissions (tick < 0) have no channel
                (counts,) = shared_channel([self.cfg], self.n, self.seed, [self.episode], tick,
                                           self.pos[None], self.r_comm, [lost], [delay])
                add_counts(self.channel, counts)
            self._draws[tick] = (lost, delay)
        return self._draws[tick]

    def route(self, sender: int, layer: int, tick: int | None = None) -> list[tuple[int, int]]:
        """(receiver index, delay in ticks) for every robot that hears `sender`'s broadcast of
        `layer` (2: the handshake, whose k-th transmission of a board draws as tick -1 - k) sent at
        `tick`."""
        js, delays = self.route_arrays(sender, layer, tick)
        return list(zip(js.tolist(), delays.tolist(), strict=True))

    def tick_table(self, tick: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Every broadcast of `tick` at once: (heard, delay), each (2, N, N) [layer, sender, receiver]:
        the receiver is in range and the loss draw kept it, and the delay it then has (route() of
        every sender and layer)."""
        lost, delay = self._draw(self.tick if tick is None else tick)
        return self.in_range[None] & ~lost[:2], delay[:2]

    def route_arrays(self, sender: int, layer: int, tick: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """route() as two arrays: receivers (ascending) and their delays."""
        lost, delay = self._draw(self.tick if tick is None else tick)
        js = np.flatnonzero(self.in_range[sender] & ~lost[layer, sender])
        return js, delay[layer, sender, js]


def in_range(pos: np.ndarray, r_comm: float) -> np.ndarray:
    """(..., N, N) bool: j within r_comm of i (never i itself); symmetric."""
    diff = pos[..., None, :, :] - pos[..., :, None, :]
    n = pos.shape[-2]
    return ((diff**2).sum(-1) < r_comm**2) & ~np.eye(n, dtype=bool)


class BatchedRadio:
    """E episodes' radio, a whole tick at a time: for every receiver i and sender j, the tick of the
    newest layer-0 and layer-1 copy of j's messages that i holds (episode k is `episode0 + k` of
    `seed`, one RadioConfig per episode)."""

    def __init__(self, cfgs: list[RadioConfig], n: int, seed: int, episode0: int, r_comm: float):
        self.cfgs, self.n, self.seed, self.episode0, self.r_comm = list(cfgs), n, seed, episode0, r_comm
        e = len(self.cfgs)
        self.ring = max([c.max_delay for c in self.cfgs] + [0]) + 1
        self.newest = np.full((e, 2, n, n), NEVER, dtype=np.int64)  # [e, layer, receiver, sender]
        self.held_before = self.newest[:, 0].copy()
        self.arriving = np.full((self.ring, e, 2, n, n), NEVER, dtype=np.int64)
        self.tick = -1
        self.counts = {"delivered": 0, "late": 0, "lost": 0}
        self.channel: list[dict] = [{} for _ in self.cfgs]  # per episode: the shared channel's counts
        #: this tick's layer-2 draws per episode, (lost, delay) (N, N) [sender, receiver], None for
        #: a clean radio: what a SHAPE relay of the tick meets (trainer/shape_flood.py)
        self.layer2: list[tuple[np.ndarray, np.ndarray] | None] = [None] * e

    def step(self, tick: int, pos: np.ndarray) -> np.ndarray:
        """Route every broadcast of `tick` (robots at true positions `pos` (E, N, 2)); returns the
        (E, 2, N, N) [e, layer, receiver, sender] tick of the newest copy each receiver holds."""
        if tick != self.tick + 1:
            raise ValueError(f"radio at tick {self.tick} stepped to tick {tick}: ticks go one at a time")
        self.tick = tick
        slot = tick % self.ring
        np.maximum(self.newest, self.arriving[slot], out=self.newest)
        self.arriving[slot] = NEVER
        #: (E, N, N) tick of the newest layer-0 copy each receiver holds as `tick` begins: what came
        #: in late up to now, none of this tick's own broadcasts (a board's stage a reads these)
        self.held_before = self.newest[:, 0].copy()
        hear = in_range(np.asarray(pos), self.r_comm)  # (E, N, N), symmetric
        tables = [None if cfg.ideal else draws(cfg, self.n, self.seed, self.episode0 + k, tick)
                  for k, cfg in enumerate(self.cfgs)]
        if any(cfg.shared for cfg in self.cfgs):
            lost_all = [t[0] if t is not None else None for t in tables]
            delay_all = [t[1] if t is not None else None for t in tables]
            episodes = [self.episode0 + k for k in range(len(self.cfgs))]
            counts = shared_channel(self.cfgs, self.n, self.seed, episodes, tick, np.asarray(pos),
                                    self.r_comm, lost_all, delay_all)
            for k, more in enumerate(counts):
                add_counts(self.channel[k], more)
        for k, cfg in enumerate(self.cfgs):
            if cfg.ideal:
                self.layer2[k] = None
                now = hear[k][None, :, :]
                self.newest[k] = np.where(now, tick, self.newest[k])
                self.counts["delivered"] += 2 * int(hear[k].sum())
                continue
            lost, delay = tables[k]
            self.layer2[k] = (lost[2], delay[2])
            # draws are [layer, sender, receiver]; the state is [layer, receiver, sender]
            got = hear[k][None] & ~lost[:2].transpose(0, 2, 1)
            d = delay[:2].transpose(0, 2, 1)
            self.counts["lost"] += int((hear[k][None] & ~got).sum())
            self.counts["delivered"] += int((got & (d == 0)).sum())
            self.counts["late"] += int((got & (d > 0)).sum())
            self.newest[k] = np.where(got & (d == 0), tick, self.newest[k])
            for dd in range(1, cfg.max_delay + 1):
                put = got & (d == dd)
                if put.any():
                    ring = self.arriving[(tick + dd) % self.ring, k]
                    ring[put] = np.maximum(ring[put], tick)
        return self.newest

    def ages(self, tick: int, pos: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Step to `tick`; (age0, age1) (E, N, N) [receiver, sender] in ticks (huge: no copy)."""
        newest = self.step(tick, pos)
        age = torch.from_numpy(tick - newest)
        return age[:, 0], age[:, 1]
