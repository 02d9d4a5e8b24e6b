"""The batched world in free-running time: E x N boards, each on its own crystal (the model of
runtime/free_local.py's emulated-time team, batched for `swarmform eval --clock free` and training).

The world takes `substeps` physics steps of dt / S a period; board i ticks on its crystal
(hil_sim/free_clocks.py: drift, phase, phase lock), senses the world as it is at its tick, and its
ACTION moves the robot from the instant it lands until the next one.  Board i's m-th tick is its
*round* m, and a round runs as a board's does (firmware/core/board.c, EPISODE_FREE), in time:
  tick      tau_i: the sensing of the physics step it falls in; stage a; layer 0 out.
  layer 0   waits until every kept neighbour's round-m message is in, or tau_i + window (the
            board's layer timeout); c0_i is when it ends.  A neighbour's message is in if the radio
            carried it (in range at the sender's tick, the loss draw of label m kept it) and it came
            by then; otherwise the newest older copy counts, as a board's cache holds it.
  layer 1   the same from c0_i, for the neighbours layer 0 used; their messages go out at c0_j.
  ACTION    at c1_i: it lands then, and the board's odometry counts the one before it until then.
  lock      each board's phase lock hears every round's layer-0 arrivals (hil_sim/free_clocks.py).
The radio has no latency here (the emulated-time team's is whole periods: not modelled).

The computations of a round (placement, observation, the three stages, the safety layer) are the
batched twins', run once for the whole team when the round's last board has sensed: no board's
round depends on another's round-m sensing, only on its messages, whose timing is above.  That is
exact while every ACTION of a round lands after the round's last tick senses (a phase-locked team
ticks within a few milliseconds); an ACTION that was due earlier lands late, from the physics step
the round is computed in, and is counted (`stats["late_landings"]`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from swarmform.hil_sim.free_clocks import DRIFT, BatchedClocks
from swarmform.hil_sim.radio import RadioConfig, draws, in_range
from swarmform.hil_sim.sensing import Sensing, sense
from swarmform.hil_sim.start import sample_batch
from swarmform.hil_sim.templates import Template
from swarmform.hil_sim.world import World
from swarmform.spec.features import A_MAX, K_MAX
from swarmform.spec.link_timing import CLOCK_SYNC, FREE_SUBSTEPS, free_layer_timeout_ms
from swarmform.spec.world import DEFAULT, WorldConfig

from .contract import keep_nearest
from .handshake import world_handshake
from .held_copies import MessageHistory
from .observe import body_velocity, observe
from .placement import SwarmPlacement
from .safety import apply as safety_filter

_NEVER = -(1 << 40)  # no copy yet (hil_sim.radio.NEVER)
_SPAN_MAX = 4.0  # board.c BOARD_SPAN_MAX: a longer period is a stalled board


@dataclass(frozen=True)
class FreeTime:
    """How a free-running team keeps time: the world's substeps, the crystals and the lock."""

    substeps: int = FREE_SUBSTEPS
    sync: float = CLOCK_SYNC
    drift: float = DRIFT
    rate: float = 10.0
    window_ms: float | None = None  # the boards' layer timeout (default: spec free_layer_timeout_ms)
    clock_seed: int | None = None  # the crystals' seed (default: the episodes' seed, as free_local)
    clocks: tuple | None = None  # (drift, phase) per board instead of the draws (a test's)

    @property
    def window(self) -> float:
        return float(free_layer_timeout_ms(self.rate) if self.window_ms is None else self.window_ms)


class _RoundView:
    """The world as the boards' programs read it in one round (observe, placement, safety): each
    robot's own sensing, velocity and heading at its own tick, its own last ACTION, and the copies
    the round's timing gave it."""

    def __init__(self, world: World, cfg: WorldConfig, t: int, snap: dict, last_action, held_action,
                 held_span, held_before: np.ndarray, ages, robot_state: dict):
        self._world, self.cfg, self.t = world, cfg, t
        self.episodes, self.n, self.dtype, self.device = world.episodes, world.n, world.dtype, world.device
        self._sensed = snap["sensing"]
        self.vel, self.heading = snap["vel"], snap["heading"]
        self.last_action, self.held_action, self.held_span = last_action, held_action, held_span
        self.radio = type("HeldBefore", (), {"held_before": held_before})()
        self._ages = ages
        self.z, self.robot_state, self.templates = world.z, robot_state, world.templates
        self.shape_epoch = world.shape_epoch

    def sense(self) -> Sensing:
        return self._sensed

    def message_ages(self):
        return self._ages

    @property
    def slot(self):
        return self._world.slot

    @property
    def d_pair(self):
        return self._world.d_pair

    def set_slots(self, slot) -> None:
        self._world.set_slots(slot)


class _Episodes:
    """A few episodes of the world, as a trial round's boards read it (their own slots kept here)."""

    def __init__(self, world: World, idx: torch.Tensor):
        self.episodes, self.n, self.dtype, self.device = len(idx), world.n, world.dtype, world.device
        self.z, self.slot, self.shape_epoch = world.z[idx], world.slot[idx].clone(), world.shape_epoch
        self.templates = [world.templates[i] for i in idx.tolist()]

    def set_slots(self, slot) -> None:
        self.slot = slot

    @property
    def d_pair(self):
        raise AttributeError("a trial round reads its neighbours' points from their copies, not d_pair")


class _Landing:
    """Each robot's ACTION from the instant it lands: a physics step's command is each robot's
    actions weighted by how long each held in it (runtime/free_local.py's "landed")."""

    def __init__(self, e: int, n: int, step_ms: float):
        self.cur = torch.zeros(e, n, 2, dtype=torch.float64)
        self.pend = torch.zeros(e, n, 2, dtype=torch.float64)
        self.at = torch.full((e, n), np.inf, dtype=torch.float64)
        self.step_ms = step_ms
        self.late = 0

    def add(self, at: np.ndarray, action: torch.Tensor, rows: np.ndarray, now_ms: float) -> None:
        """The ACTIONs of `rows` land at `at` (ms); one due before `now_ms` (the world is past it)
        lands now, and is counted late."""
        rows_t, at_t = torch.from_numpy(rows), torch.from_numpy(at)
        self.late += int((rows_t & (at_t < now_ms)).sum())
        self.pend = torch.where(rows_t.unsqueeze(-1), action.to(torch.float64), self.pend)
        self.at = torch.where(rows_t, at_t.clamp(min=now_ms), self.at)

    def command(self, s: int) -> torch.Tensor:
        a = s * self.step_ms
        lands = self.at < a + self.step_ms
        old = ((self.at - a) / self.step_ms).clamp(0.0, 1.0).unsqueeze(-1)
        cmd = torch.where(lands.unsqueeze(-1), self.cur * old + self.pend * (1.0 - old), self.cur)
        self.cur = torch.where(lands.unsqueeze(-1), self.pend, self.cur)
        self.at = torch.where(lands, torch.full_like(self.at, np.inf), self.at)
        return cmd


def _rows(per_step: dict, idx: np.ndarray, key: str):
    """Compose (E, N, ...) from per-step tensors: row [e, i] from the step idx[e, i]."""
    out = None
    for s in np.unique(idx).tolist():
        v = per_step[s][key]
        rows = torch.from_numpy(idx == s)
        rows = rows.reshape(rows.shape + (1,) * (v.dim() - 2))
        out = v.clone() if out is None else torch.where(rows, v, out)
    return out


def run_free(actor, template: Template, seed: int, episodes: int, horizon: int, *,
             cfg: WorldConfig = DEFAULT, radio: RadioConfig | None = None, free: FreeTime = FreeTime(),
             safety: bool = True, first_episode: int = 0, dtype: torch.dtype = torch.float32,
             noise=None, max_age: int = A_MAX, forced=None,
             on_round=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Episodes first_episode.. of `seed` (swarmform eval's) in free-running time, the actor deciding
    (deterministic, a = tanh(mu)), the safety layer after it when `safety`: (final positions (E, N, 2),
    contact onsets per tick (E,), stats).  dtype: the actor's features and messages (an actor in
    float64 for float64); noise: sensing noise (drawn when a board first senses a step); max_age:
    the oldest copy a board uses (0: the rule before contract v2, as ActorPolicy).  A test's
    teacher forcing: `forced(s)` gives physics step s's (E, N, 2) command instead of the landed
    ACTIONs, and `on_round(m, tau, c1, action)` sees every round and may return the (E, N, 2)
    ACTIONs the boards sent, which the boards' memory then holds."""
    if radio is not None and (radio.latency or radio.jitter or radio.phase):
        raise ValueError(f"radio {radio.label()}: the free-running world has no latency, jitter or "
                         "modelled clock phases (the boards' own clocks are the phases)")
    team = _FreeTeam(actor, template, seed, episodes, cfg, radio or RadioConfig(), free, safety,
                     first_episode, noise, dtype, max_age)
    team.forced, team.on_round = forced, on_round
    return team.run(horizon)


@dataclass
class _Timing:
    """One round's timing (module docstring): ms on the world's clock; ages and radio [e, i, j]."""

    c0: np.ndarray
    c1: np.ndarray
    hear0: np.ndarray
    hear1: np.ndarray
    age0: np.ndarray
    age1: np.ndarray


class _FreeTeam:
    """E x N boards in free-running time over one sub-stepped batched world (run_free)."""

    def __init__(self, actor, template, seed, episodes, cfg, radio, free, safety, first_episode,
                 noise=None, dtype: torch.dtype = torch.float32, max_age: int = A_MAX):
        n, self.s_per = template.n, free.substeps
        self.fine = replace(cfg, dt=cfg.dt / self.s_per, dtheta_max=cfg.dtheta_max / self.s_per)
        # a step's sensing is made when a board first reads it (steps below), its noise drawn then
        self.world = World(n, self.fine, noise)
        self.world.load(sample_batch(n, seed, episodes, cfg, first_episode=first_episode), template,
                        noise_seed=seed * 1_000_003 + first_episode)
        e = self.world.episodes
        self.actor, self.cfg, self.radio, self.safety = actor, cfg, radio, safety
        self.seed, self.first_episode, self.n, self.e = seed, first_episode, n, e
        self.period = 1000.0 / free.rate
        self.step_ms, self.window = self.period / self.s_per, free.window
        clock_seed = seed if free.clock_seed is None else free.clock_seed
        self.clocks = BatchedClocks(e, n, clock_seed, first_episode, free.rate, free.drift, free.sync,
                                    list(free.clocks) if free.clocks else None)
        self.land = _Landing(e, n, self.step_ms)
        self.history = MessageHistory(e, n, actor.hidden, dtype=dtype)
        self.h = actor.initial_state(e, n).to(dtype)
        self.a_prev = torch.zeros(e, n, 2, dtype=torch.float64)  # each board's last ACTION
        self.a_before = torch.zeros_like(self.a_prev)  # ... and the one before it
        self.newest = np.full((2, e, n, n), _NEVER, dtype=np.int64)  # [layer, e, i, j]: round held
        self.last_sense = self.last_action = None  # each board's ms of its last SENSE and ACTION
        self.steps: dict[int, dict] = {}  # physics step -> the world's state then
        self.onsets = torch.zeros(e, dtype=torch.long)
        self._touched = self._touched_before = None
        self.early = 0  # ACTIONs taken before their round's last tick (trial rounds)
        self.dtype, self.max_age, self.forced, self.on_round = dtype, max_age, None, None
        self._lost: tuple = (-1, None)
        # the boards' slot handshake on the run's radio, before the first round (trial rounds copy it)
        hs = world_handshake(self.world, radio, seed, first_episode)
        self.world.robot_state["placement"] = SwarmPlacement(self.world, handshake=hs)

    # ---- the world ---------------------------------------------------------------------------------
    def _keep_step(self) -> None:
        w = self.world
        if w.t not in self.steps:
            self.steps[w.t] = {"pos": w.positions(), "pos_t": w.pos.clone(), "vel": w.vel.clone(),
                               "heading": w.heading.clone()}

    def _step(self) -> None:
        w = self.world
        cmd = self.land.command(w.t)
        w.step(cmd if self.forced is None else self.forced(w.t))
        self._touched = w.contact.clone() if self._touched is None else self._touched | w.contact
        if w.t % self.s_per == 0:  # a period's contact onsets, as hil_sim.server counts them
            before = self._touched_before
            self.onsets += (self._touched if before is None else self._touched & ~before).sum(1)
            self._touched_before, self._touched = self._touched, None

    def run(self, horizon: int) -> tuple[np.ndarray, np.ndarray, dict]:
        w, end, m = self.world, horizon * self.s_per, 0
        while w.t < end:
            if m == 0:  # the boards' first ticks: in phase with the first message each hears
                lost0 = np.stack([draws(self.radio, self.n, self.seed, self.first_episode + k, 0)[0][0]
                                  for k in range(self.e)])  # [e, sender, receiver]
                reach = in_range(w.positions(), self.cfg.r_comm) & ~lost0
                self.first_order = self.clocks.start_in_phase(reach.transpose(0, 2, 1))
            tau = self.clocks.due(m)
            at = np.floor(tau / self.step_ms).astype(np.int64)  # the physics step each board senses
            taken = np.zeros((self.e, self.n), dtype=bool)  # ACTIONs of this round already landed
            need = int(at.max())  # the world must reach every tick, then every layer-1 send (c0)
            sent1 = False
            while True:
                self._keep_step()
                s = w.t
                if s >= end:
                    break
                if s >= need and not sent1:  # every board has sensed: when each sends its m1
                    c0 = self._timing(m, tau, at, np.ones_like(at, dtype=bool)).c0
                    need, sent1 = max(need, int(np.floor(c0 / self.step_ms).max())), True
                if s >= need:
                    break
                # before the step s -> s + 1: an ACTION due in it lands now, from a trial round (its
                # board's ACTION does not depend on the boards still to sense or to send)
                known = at <= s
                if known.any():
                    tm = self._timing(m, tau, np.minimum(at, s), known)
                    due = known & ~taken & (tm.c1 < (s + 1) * self.step_ms)
                    if due.any():
                        eps = np.flatnonzero(due.any(-1))
                        act = torch.zeros(self.e, self.n, 2, dtype=torch.float64)
                        act[torch.from_numpy(eps)] = self._trial(m, tau, np.minimum(at, s), tm, eps)
                        self.land.add(tm.c1, act, due, s * self.step_ms)
                        taken |= due
                        self.early += int(due.sum())
                self._step()
            if w.t >= end:
                break
            tm = self._timing(m, tau, at, np.ones_like(at, dtype=bool))
            act = self._compute(m, tau, at, tm)
            self.land.add(tm.c1, act, ~taken, w.t * self.step_ms)
            for s in [k for k in self.steps if k < w.t - 2 * self.s_per]:  # a later round may sense these
                del self.steps[s]
            m += 1
        stats = {"rounds": m, "late_landings": self.land.late, "early_landings": self.early,
                 "handshake": w.robot_state.get("handshake"),
                 "phase_spread": _spread(self.clocks.last, self.period)}
        return w.positions(), self.onsets.numpy(), stats

    # ---- a round -----------------------------------------------------------------------------------
    def _timing(self, m: int, tau: np.ndarray, at: np.ndarray, known: np.ndarray) -> _Timing:
        """When each board's layers end (module docstring).  A board not known to have sensed yet
        counts as heard by everyone (it cannot end an earlier board's wait before its own tick)."""
        e, n, window = self.e, self.n, self.window
        snap = _compose(self.steps, at, self.world)
        kept = keep_nearest(snap["sensing"].mask, snap["sensing"].range, K_MAX).numpy()
        if self._lost[0] != m:  # the radio's loss draws of label m, [e, layer, sender, receiver]
            self._lost = (m, np.stack([draws(self.radio, n, self.seed, self.first_episode + k, m)[0][:2]
                                       for k in range(e)]))
        lost = self._lost[1]
        unknown = ~known[:, None, :]  # [e, receiver, sender]
        hear0 = ((_sender_rows(self.steps, at, self.cfg.r_comm) & ~lost[:, 0]).transpose(0, 2, 1)) | unknown
        # Same-instant order is the emulated-time team's: messages, then deadlines (by board index),
        # then ticks.  A tick's message at a receiver's deadline misses it.
        ti, tj = tau[:, :, None], tau[:, None, :]
        fresh0 = hear0 & (tj < ti + window)
        all0 = ~(kept & ~fresh0).any(-1)
        c0 = np.where(all0, np.maximum(tau, np.where(kept & fresh0, tj, -np.inf).max(-1)), tau + window)
        age0 = np.where(hear0 & ((tj < c0[:, :, None]) | ((tj == c0[:, :, None]) & all0[:, :, None])),
                        0, m - self.newest[0])
        mask0 = kept & (age0 <= A_MAX)
        # layer 1 goes out at c0: in range at the step then (a trial round, before the world is
        # there: heard, as a board still to sense)
        at1 = np.floor(c0 / self.step_ms).astype(np.int64)
        later = ~(known & (at1 <= self.world.t))[:, None, :]
        at1 = np.minimum(at1, self.world.t)
        hear1 = ((_sender_rows(self.steps, at1, self.cfg.r_comm) & ~lost[:, 1]).transpose(0, 2, 1)) | later
        # the layer-1 deadline, whole ms after c0 on the board's clock; a board is polled at each of
        # its deadlines, so layer 0's (tau + window) ends layer 1 when c0 fell in tau's millisecond
        d1 = np.where(np.floor(c0) == np.floor(tau), tau + window, c0 + window)
        polled = ~all0  # a board whose layer 0 ended at its deadline sends m1 from that poll
        cj = c0[:, None, :]
        lower = np.arange(n)[None, None, :] < np.arange(n)[None, :, None]  # sender index < receiver's
        tie = polled[:, None, :] & ~lower  # a poll of a later board at the same instant comes after
        di = d1[:, :, None]
        fresh1 = hear1 & ((cj < di) | ((cj == di) & ~tie))
        all1 = ~(mask0 & ~fresh1).any(-1)
        c1 = np.where(all1, np.maximum(c0, np.where(mask0 & fresh1, cj, -np.inf).max(-1)), d1)
        c1i = c1[:, :, None]
        by_c1 = (cj < c1i) | ((cj == c1i) & (all1[:, :, None] | ~tie))
        age1 = np.where(hear1 & by_c1, 0, m - self.newest[1])
        return _Timing(c0, c1, hear0, hear1, age0, age1)

    def _act(self, m, tau, snap, tm, team, state, history, h, a_prev, a_before, newest0, last_sense,
             last_action):
        """One round of the boards `team` holds (the world, or a few of its episodes): (ACTIONs,
        observation, GRU state, view)."""
        ms = np.floor(tau)  # the odometry's held command and span, on each board's clock (board.c)
        if last_sense is None:
            before, span = np.zeros_like(ms), np.ones_like(ms)
        else:
            per = ms - last_sense
            late = last_action - last_sense
            before = np.where(per > 0, np.minimum(late / np.maximum(per, 1), 1.0), 0.0)
            span = np.where(per > 0, np.minimum(per / (1000.0 * self.cfg.dt), _SPAN_MAX), 1.0)
        b = torch.from_numpy(before).unsqueeze(-1)
        view = _RoundView(team, self.cfg, m, snap, a_prev, b * a_before + (1 - b) * a_prev,
                          torch.from_numpy(span), newest0,
                          (torch.from_numpy(tm.age0), torch.from_numpy(tm.age1)), state)
        with torch.no_grad():
            obs = observe(view, dtype=self.dtype, history=history, max_age=self.max_age)
            mu, h = self.actor(obs.node, obs.edge, obs.mask, h, obs.copies)
            act = torch.tanh(mu).to(torch.float64)
            act = safety_filter(view, act) if self.safety else act.clamp(-1.0, 1.0)
        return act, obs, h, view

    def _trial(self, m: int, tau: np.ndarray, at: np.ndarray, tm: _Timing, eps: np.ndarray) -> torch.Tensor:
        """A trial round of episodes `eps` only, on a copy of their boards' memory: the (len(eps), N, 2)
        ACTIONs, of which those whose inputs are all in are the round's own."""
        w, idx = self.world, torch.from_numpy(eps)
        state = {k: v.select(idx) if k == "placement" else v.index_select(0, idx) if torch.is_tensor(v) else v
                 for k, v in w.robot_state.items()}
        team = _Episodes(w, idx)
        history = self.history.select(idx)
        snap = _compose(self.steps, at, self.world, eps)
        sub = _Timing(*(getattr(tm, f)[eps] for f in ("c0", "c1", "hear0", "hear1", "age0", "age1")))
        pick = (lambda a: None if a is None else a[eps])
        act, _, _, _ = self._act(m, tau[eps], snap, sub, team, state, history, self.h[idx], self.a_prev[idx],
                                 self.a_before[idx], self.newest[0][eps], pick(self.last_sense),
                                 pick(self.last_action))
        return act

    def _compute(self, m: int, tau: np.ndarray, at: np.ndarray, tm: _Timing) -> torch.Tensor:
        """The round's placement, observation, stages and safety layer for every board, and what the
        boards remember from it (a trial round, _trial, keeps nothing)."""
        w = self.world
        snap = _compose(self.steps, at, self.world)
        act, obs, h, view = self._act(m, tau, snap, tm, w, w.robot_state, self.history, self.h, self.a_prev,
                                      self.a_before, self.newest[0], self.last_sense, self.last_action)
        self.history.push(obs.copies, body_velocity(view))
        self.h = h
        self.newest[0] = np.where(tm.hear0, m, self.newest[0])
        self.newest[1] = np.where(tm.hear1, m, self.newest[1])
        # the phase lock: round m's layer-0 arrivals before each board's tick (at one instant, as the
        # emulated-time team's event queue orders ticks: the first ones as they ran, then by index),
        # then the rest after it
        ti, tj = tau[:, :, None], tau[:, None, :]
        order = self.first_order if m == 0 else np.broadcast_to(np.arange(self.n), tau.shape).copy()
        first = (tj < ti) | ((tj == ti) & (order[:, None, :] < order[:, :, None]))
        arrival = np.broadcast_to(tj, tm.hear0.shape)
        self.clocks.heard(arrival, tm.hear0 & first, order)
        self.clocks.ticked(tau)
        self.clocks.heard(arrival, tm.hear0 & ~first, order)
        if self.on_round is not None:  # a test's: the ACTIONs the boards sent, if it gives them
            sent = self.on_round(m, tau, tm.c1, act)
            act = act if sent is None else torch.as_tensor(sent, dtype=act.dtype)
        self.a_before, self.a_prev = self.a_prev, act
        self.last_sense, self.last_action = np.floor(tau), np.floor(tm.c1)
        return act


def _compose(steps: dict, at: np.ndarray, world: World, eps: np.ndarray | None = None) -> dict:
    """Each board's sensing, velocity and heading at the physics step it sensed (the step's sensing
    made once, when a board first senses it, with the world's noise and generator)."""
    for s in np.unique(at).tolist():
        if "sensing" not in steps[s]:
            steps[s]["sensing"] = sense(steps[s]["pos_t"], steps[s]["heading"], world.cfg, world.noise,
                                        world._gen)
    out = {"vel": _rows(steps, at, "vel"), "heading": _rows(steps, at, "heading")}
    parts = {f: _rows({s: {f: getattr(v["sensing"], f)} for s, v in steps.items() if "sensing" in v}, at, f)
             for f in ("mask", "rel_pos", "rel_heading", "range")}
    out["sensing"] = Sensing(**parts)
    if eps is not None:  # a trial round's episodes
        idx = torch.from_numpy(eps)
        out = {"vel": out["vel"][idx], "heading": out["heading"][idx],
               "sensing": Sensing(**{f: getattr(out["sensing"], f)[idx] for f in parts})}
    return out


def _sender_rows(steps: dict, at: np.ndarray, r_comm: float) -> np.ndarray:
    """(E, N, N) [sender, receiver]: in range at the sender's step (hil_sim.radio.in_range)."""
    out = None
    for s in np.unique(at).tolist():
        r = in_range(steps[s]["pos"], r_comm)
        rows = (at == s)[..., None]
        out = r if out is None else np.where(rows, r, out)
    return out


def _spread(last: np.ndarray, period: float) -> np.ndarray:
    """Per episode, the narrowest arc of the period that holds every board's last tick (a fraction)."""
    ph = np.sort(np.mod(last, period) / period, axis=-1)
    gaps = np.diff(np.concatenate([ph, ph[:, :1] + 1.0], -1), axis=-1)
    return 1.0 - gaps.max(-1)
