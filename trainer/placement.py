"""The shared template placement and local slot swaps: what every board runs before its policy, batched.

firmware/core/placement.c is the same algorithm on one board (board.c runs it on every SENSE); the
tests hold the C, fed the world's frames, to this file tick for tick.  The policy reads its
result as the `target` node feature (trainer/contract.py, v3).

Distances alone do not tell a robot where its slot is, and a robot whose short-edge partners are out
of range is pushed away by the long edges it does see: at N = 21 one episode in four split the team.
So every board also keeps an estimate of where the template sits, and the team agrees on it by
talking to neighbours only:

  placement  robot i holds the template's origin c_i and x-axis o_i (a unit vector) in its own
             body frame.  Each tick it (1) moves them by its own odometry (the turn it commanded and the
             displacement it measured), then (2) averages them with every neighbour's copy, brought
             into its body frame by the relative pose it sensed at the tick that copy was sent,
             c_j -> p_ij + R(th_j - th_i) c_j, and then by its own odometry since (pairing a copy
             with today's pose instead drags the estimate along with every robot's last step and
             turn: the estimates then drift by centimetres and tens of degrees).  Starting
             from "the template sits on me, along my heading", the estimates converge to one placement
             (multi-hop: a robot hears of robots it never sees), and its slot's point
             target_i = c_i + R(o_i) q_{rho_i} is where it should drive, in its own body frame.
  swaps      which robot takes which point is the team's choice (the scorer matches by the Hungarian
             method), so neighbours swap slots when that brings both nearer their points:
             gain_ij = |t(q_i)|^2 + |p_j - t(q_j)|^2 - |t(q_j)|^2 - |p_j - t(q_i)|^2
                     = 2 p_j . R(o_i)(q_i - q_j).
             Handshake over a lossy, late radio: i proposes j in its message (its best neighbour, by a
             margin); when i's newest copy of j proposes i and i's own message of that tick proposed j,
             i takes the slot j held in that copy and stays pending.  A copy of j holding i's old
             slot confirms the swap.  Once j has had every usable copy of the proposal (copies sent
             from SWAP_DECIDED ticks after it), an unconfirmed copy without it means j never took
             part: i takes its old slot back (only j could have taken it).  Both stay pending,
             proposing to nobody, until that window closes, so every copy judged shows this swap's
             outcome and nothing later.

Every input is the robot's own odometry, its sensing (relative pose of neighbours in range) and
what neighbours sent in their layer-0 message: c, o, the slot it holds, that slot's point q and
the proposal.  A board is told only its starting slot's point (EPISODE); it learns the points of
the slots it trades into from the partner's message, so its memory of the shape does not grow
with the team.  At stage a of tick t a board uses the newest copies
it held before tick t's exchange (those that came in late at the start of tick t included), so
the estimate it sends at tick t never waits for that tick's messages.  The world's radio
(hil_sim.radio, `held_before`) decides which copies those are; without a radio, every message of
tick t - 1 from a robot then in range.
"""

from __future__ import annotations

import copy

import torch

from swarmform.hil_sim.sensing import body_velocity
from swarmform.spec.features import A_MAX, K_MAX

from .contract import keep_nearest
from .handshake import world_handshake
from .shape_flood import ShapeFlood

SWAP_MARGIN = 0.05  # gain (in d^2) a swap must bring: no swapping back and forth over noise
SWAP_DECIDED = A_MAX + 2  # ticks after the proposals by which the partner has had every usable copy
SWAP_PENDING_TICKS = 16  # then ticks a swap stays open to a revert (50 % loss misses 16 copies: 2e-5)
# A board whose safety layer (trainer/safety.py) has changed its command BLOCKED_TICKS ticks running,
# BLOCKED_FAR or more from its point, is blocked: its point lies behind robots it may not pass.  A swap
# that involves a blocked board (its own flag, or the flag in its partner's copy) needs only a gain
# above BLOCKED_MARGIN (in d^2, below zero): handing the point to the neighbour in front of it, which
# can step in, costs a little in summed squared distance and frees the team.
BLOCKED_TICKS = 5
BLOCKED_FAR = 0.5  # in d
BLOCKED_MARGIN = -0.5  # in d^2
_L = A_MAX + 2  # sent-message history: ages 0..A_MAX + 1 relative to the current tick


def targets(world) -> torch.Tensor:
    """This tick's (E, N, 2) body-frame targets of every robot of `world`: its boards' SwarmPlacement
    (kept in world.robot_state, new at every episode start) ticked once per world tick, however many
    policies (the actor, the teacher labelling its states) ask."""
    state = world.robot_state
    if state.get("placement_t") != world.t or "placement" not in state:
        if "placement" not in state:
            state["placement"] = SwarmPlacement(world)
        state["placement_targets"] = state["placement"].tick(world)
        state["placement_t"] = world.t
    return state["placement_targets"]


def rotate(o: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """R(o) v for unit vectors o = (cos, sin), broadcasting over leading axes."""
    return torch.stack([o[..., 0] * v[..., 0] - o[..., 1] * v[..., 1],
                        o[..., 1] * v[..., 0] + o[..., 0] * v[..., 1]], -1)


class SwarmPlacement:
    """The placement estimates and swap handshakes of E x N boards, stepped once per world tick.

    Call `tick(world)` at the start of every tick, before any policy acts: it updates every
    robot's estimate and slot (writing the slots into the world: they are what each robot knows of
    itself) and returns the (E, N, 2) targets in each robot's body frame, in metres."""

    def __init__(self, world, margin: float = SWAP_MARGIN, swaps: bool = True, handshake=None):
        e, n, dt = world.episodes, world.n, world.dtype
        self.margin, self.swaps_on = margin * world.cfg.d ** 2, swaps
        # the shapes the boards have been told, by epoch: [0] the start shape, then each command's
        # (World.command_shape), each (E, N, 2) by slot; which one a board holds is its own
        self.shapes = [torch.stack([torch.as_tensor(t.points, dtype=dt) for t in world.templates])]
        self.flood = ShapeFlood(e, n)  # the boards' SHAPE flood (firmware/core/shape.c)
        self.c = torch.zeros(e, n, 2, dtype=dt)  # the template's origin, in each robot's body frame
        self.o = torch.zeros(e, n, 2, dtype=dt)
        self.o[..., 0] = 1.0  # ... and its x-axis: at first along the robot's heading
        # the slots the boards claim in their handshake (trainer/handshake.py, the C's twin), not
        # the world's ranks: a wrong, late or provisional claim is what the team starts with
        hs = world_handshake(world) if handshake is None else handshake
        world.robot_state["handshake"] = hs
        self.slot = torch.as_tensor(hs.slot, dtype=torch.long, device=world.slot.device)
        world.set_slots(self.slot)
        # what every robot sent 0..A_MAX + 1 ticks ago (index 0: this tick, filled by tick())
        self.sent_co = torch.zeros(_L, e, n, 4, dtype=dt)
        self.sent_slot = self.slot.expand(_L, -1, -1).clone()
        self.sent_q = self.own_q().expand(_L, -1, -1, -1).clone()  # the point of that slot, then
        self.sent_epoch = torch.zeros((_L, e, n), dtype=torch.long)  # the shape each message was sent in
        self.sent_prop = torch.full((_L, e, n), -1, dtype=torch.long)
        self.sent_blocked = torch.zeros((_L, e, n), dtype=torch.bool)  # the blocked flag of each message
        self.far = torch.zeros((e, n), dtype=torch.bool)  # the last tick's target >= BLOCKED_FAR away
        self.blocked_margin = BLOCKED_MARGIN * world.cfg.d ** 2
        self.blocked_far = BLOCKED_FAR * world.cfg.d
        # what every robot sensed 0..A_MAX + 1 ticks ago (rel_pos, rel_heading, 1 where kept),
        # and its own motion since: x_now = R(odo_turn[a]) x_then + odo_shift[a]
        self.seen = torch.zeros(_L, e, n, n, 4, dtype=dt)
        self.odo_turn = torch.zeros(_L, e, n, dtype=dt)
        self.odo_shift = torch.zeros(_L, e, n, 2, dtype=dt)
        self.prop = torch.full((e, n), -1, dtype=torch.long)  # partner proposed in the last message
        self.pend = torch.full((e, n), -1, dtype=torch.long)  # partner of a pending swap
        self.pend_old = torch.zeros(e, n, dtype=torch.long)  # slot held before it
        self.pend_t = torch.zeros(e, n, dtype=torch.long)
        self.confirmed = torch.zeros(e, n, dtype=torch.bool)
        self.in_range_last: torch.Tensor | None = None  # no radio: who heard whom last tick
        self.t = world.t
        self.started = False
        self.swaps = 0  # swaps taken (each side counts), reverts counted apart
        self.reverts = 0

    # what every robot sent or sensed the last ticks: (ticks, E, ...); every other tensor is (E, ...)
    _HISTORY = frozenset({"sent_co", "sent_slot", "sent_q", "sent_epoch", "sent_prop", "sent_blocked", "seen",
                          "odo_turn", "odo_shift"})

    def select(self, episodes: torch.Tensor) -> SwarmPlacement:
        """A copy holding only `episodes` (trainer/free_time.py's trial rounds)."""
        out = copy.copy(self)
        for k, v in vars(self).items():
            if torch.is_tensor(v):
                setattr(out, k, v.index_select(1 if k in self._HISTORY else 0, episodes))
        out.shapes = [q.index_select(0, episodes) for q in self.shapes]
        out.flood = self.flood.select(episodes)
        return out

    # ---- one tick ---------------------------------------------------------------------------------
    def tick(self, world) -> torch.Tensor:
        if world.t != self.t + (1 if self.started else 0):
            raise ValueError(f"SwarmPlacement stepped at world tick {world.t} after tick {self.t}: call "
                             "tick() once per world step")
        sensed = world.sense()
        e, n = self.slot.shape
        if self.started:
            self._odometry(world)
            self.sent_co = self.sent_co.roll(1, 0)
            self.sent_slot = self.sent_slot.roll(1, 0)
            self.sent_q = self.sent_q.roll(1, 0)
            self.sent_epoch = self.sent_epoch.roll(1, 0)
            self.sent_prop = self.sent_prop.roll(1, 0)
            self.sent_blocked = self.sent_blocked.roll(1, 0)
            self.seen = self.seen.roll(1, 0)
        self.t, self.started = world.t, True
        # a formation switch (shape.c, as board.c runs it at a SENSE): the chunks heard, a command
        # handed in now, and the boards that hold a whole new shape at its label switch to it
        commands = getattr(world, "shape_commands", ())
        for c in commands:
            if c.tick == world.t:
                if c.epoch != len(self.shapes):
                    raise ValueError(f"shape command of epoch {c.epoch} after {len(self.shapes) - 1} "
                                     "switches")
                self.shapes.append(torch.as_tensor(c.points, dtype=self.shapes[0].dtype))
        self.flood.begin(world.t, commands)
        kept = keep_nearest(sensed.mask, sensed.range, K_MAX)
        self.seen[0] = torch.cat([sensed.rel_pos, sensed.rel_heading[..., None],
                                  kept[..., None].to(self.seen.dtype)], -1)
        # (E, N, N) age of the newest copy each robot holds as this tick begins (late ones included)
        if world.radio is not None:
            world.message_ages()  # routes this tick (once per tick, whoever asks first)
            held = torch.from_numpy(world.t - world.radio.held_before)
        elif self.in_range_last is not None:  # every tick-(t - 1) message reached every robot in range
            held = torch.where(self.in_range_last, 1, 1 << 20)
        else:  # the first tick: nothing received yet
            held = torch.full((e, n, n), 1 << 20)
        heard = sensed.mask & (held <= A_MAX + 1)
        usable = kept & heard
        age = held.clamp(max=A_MAX + 1)
        ei = torch.arange(e)[:, None, None]
        jj = torch.arange(n)[None, None, :]
        co_j = self.sent_co[age, ei, jj]  # (E, N, N, 4) in j's body frame
        slot_j = self.sent_slot[age, ei, jj]
        prop_j = self.sent_prop[age, ei, jj]
        q_j = self.sent_q[age, ei, jj]  # (E, N, N, 2)
        # blocked: the safety layer's count of changed commands, kept with the robots' own state
        # (SafePolicy writes it; none without the layer), and the last tick's distance to the point
        count = world.robot_state.get("safety_changed")
        self.blocked = torch.zeros_like(self.far) if count is None else self.far & (count >= BLOCKED_TICKS)
        relaxed = self.blocked[..., None] | self.sent_blocked[age, ei, jj]
        self._consensus(usable, age, co_j)
        if self.swaps_on:
            # the handshake reads every robot in range whose copy it holds, not only the K_MAX
            # nearest the policy processes: a board keeps its partner's handshake fields apart;
            # a trade is judged only on copies sent in the shape it holds (the epoch each carries)
            same = self.sent_epoch[age, ei, jj] == self.flood.epoch[..., None]
            self._settle(heard, age, slot_j)
            self._commit(heard & same, age, slot_j, prop_j)
            self._propose(sensed, usable & same, slot_j, q_j, relaxed)
        else:
            self.prop.fill_(-1)
        self.sent_co[0] = torch.cat([self.c, self.o], -1)
        self.sent_slot[0] = self.slot
        self.sent_q[0] = self.own_q()
        self.sent_epoch[0] = self.flood.epoch
        self.sent_prop[0] = torch.where(self.pend >= 0, torch.full_like(self.prop, -1), self.prop)
        self.sent_blocked[0] = self.blocked
        self.in_range_last = sensed.mask
        world.set_slots(self.slot)
        self.flood.relay(self.t, world)  # beside the layer-0 message: one chunk of a newer shape
        out = self.targets()
        self.far = out.norm(dim=-1) >= self.blocked_far
        return out

    def own_q(self) -> torch.Tensor:
        """(E, N, 2) the point of the slot each robot holds, in the shape it holds."""
        shapes = torch.stack(self.shapes)  # (epochs, E, N, 2)
        ei = torch.arange(self.slot.shape[0])[:, None]
        return shapes[self.flood.epoch, ei, self.slot]

    def targets(self) -> torch.Tensor:
        return self.c + rotate(self.o, self.own_q())

    # ---- the parts --------------------------------------------------------------------------------
    def _odometry(self, world) -> None:
        """Into this tick's body frame: turned by the commanded w, moved by the measured v.  In
        free-running time (trainer/free_time.py) the world says what the motors held since the last
        tick and for how many world steps (firmware/core/board.h, EPISODE_FREE): `held_action`,
        `held_span` (E, N); in lockstep, the last action for one step."""
        held = getattr(world, "held_action", world.last_action)
        span = getattr(world, "held_span", 1.0)
        turn = held[..., 1] * world.cfg.dtheta_max * span
        back = torch.stack([torch.cos(turn), -torch.sin(turn)], -1)  # R(-turn)
        step = body_velocity(world.heading, world.vel) * world.cfg.dt
        if not isinstance(span, float):
            step = step * span[..., None]
        self.c = rotate(back, self.c) - step
        self.o = rotate(back, self.o)
        # the motion since each earlier tick: this step after the motion up to the last tick
        turn_then = self.odo_turn.roll(1, 0)
        shift_then = self.odo_shift.roll(1, 0)
        self.odo_turn = turn_then - turn
        self.odo_shift = rotate(back, shift_then) - step
        self.odo_turn[0] = 0.0
        self.odo_shift[0] = 0.0

    def _consensus(self, usable, age, co_j) -> None:
        n = self.c.shape[1]
        ei = torch.arange(self.c.shape[0])[:, None, None]
        ii = torch.arange(n)[None, :, None]
        jj = torch.arange(n)[None, None, :]
        then = self.seen[age, ei, ii, jj]  # (E, N, N, 3): how i saw j when j sent that copy
        rel = torch.stack([torch.cos(then[..., 2]), torch.sin(then[..., 2])], -1)
        c_then = then[..., :2] + rotate(rel, co_j[..., :2])  # j's origin, in i's body frame back then
        o_then = rotate(rel, co_j[..., 2:])
        turn = self.odo_turn[age, ei, ii]  # (E, N, N): i's own motion since
        since = torch.stack([torch.cos(turn), torch.sin(turn)], -1)
        c_in = rotate(since, c_then) + self.odo_shift[age, ei, ii]
        o_in = rotate(since, o_then)
        # a copy pairs with the pose sensed when it was sent: none if j was not kept then
        w = (usable & (then[..., 3] > 0)).to(self.c.dtype).unsqueeze(-1)
        count = 1.0 + w.sum(2)
        self.c = (self.c + (w * c_in).sum(2)) / count
        o = self.o + (w * o_in).sum(2)
        self.o = o / o.norm(dim=-1, keepdim=True).clamp(min=1e-12)

    def _settle(self, usable, age, slot_j) -> None:
        """Pending swaps, judged by copies of the partner (sent at tick T + 1 or later, T the tick of
        the proposals): one holding i's old slot confirms; one sent in the window
        [T + SWAP_DECIDED, T + SWAP_DECIDED + SWAP_PENDING_TICKS), when the partner has had every
        usable copy of i's proposal, that does not hold it (unconfirmed) means it never took part."""
        pend = self.pend >= 0
        if not bool(pend.any()):
            return
        p = self.pend.clamp(min=0)[..., None]
        seen = torch.gather(usable, 2, p).squeeze(-1) & pend
        sent_at = self.t - torch.gather(age, 2, p).squeeze(-1)
        their = torch.gather(slot_j, 2, p).squeeze(-1)
        decided = self.pend_t + SWAP_DECIDED
        self.confirmed |= seen & (sent_at > self.pend_t) & (their == self.pend_old)
        revert = (seen & ~self.confirmed & (sent_at >= decided) & (sent_at < decided + SWAP_PENDING_TICKS)
                  & (their != self.pend_old))
        # a window without a copy that settles it: the partner most likely moved out of range before
        # it heard the proposal (had it taken part and been heard, it would have confirmed)
        done = pend & (self.t >= decided + SWAP_PENDING_TICKS)
        revert = revert | (done & ~self.confirmed)
        self.slot = torch.where(revert, self.pend_old, self.slot)
        self.reverts += int(revert.sum())
        self.pend = torch.where(revert | done, torch.full_like(self.pend, -1), self.pend)

    def _commit(self, usable, age, slot_j, prop_j) -> None:
        """j's newest copy proposes i, and i proposed j in its own message of that same tick, holding
        the slot it holds now: take the slot j held then.  (Without delays the copy is last tick's.)"""
        e, n = self.slot.shape
        idx = torch.arange(n)[None, :, None]
        ei = torch.arange(e)[:, None, None]
        mine = self.sent_prop[age, ei, idx]  # (E, N, N): what i proposed when j sent its copy
        held = self.sent_slot[age, ei, idx] == self.slot[..., None]
        both = usable & (prop_j == idx) & (mine == torch.arange(n)[None, None, :]) & held
        go = both.any(-1) & (self.pend < 0)
        j = both.to(torch.int8).argmax(-1)  # i proposed one robot per tick: at most one j... per age
        new = torch.gather(slot_j, 2, j[..., None]).squeeze(-1)
        self.pend_old = torch.where(go, self.slot, self.pend_old)
        sent = self.t - torch.gather(age, 2, j[..., None]).squeeze(-1)
        self.pend_t = torch.where(go, sent, self.pend_t)  # the tick both proposals were sent
        self.confirmed = self.confirmed & ~go
        self.pend = torch.where(go, j, self.pend)
        self.slot = torch.where(go, new, self.slot)
        self.swaps += int(go.sum())

    def _propose(self, sensed, usable, slot_j, q_j, relaxed) -> None:
        """The neighbour whose slot would bring both nearest their points, by the most above the
        margin (q_j: the point of j's slot, from j's copy; relaxed: the pair involves a blocked
        board, whose margin is BLOCKED_MARGIN)."""
        q_own = self.own_q()
        diff = rotate(self.o[:, :, None, :], q_own[:, :, None, :] - q_j)
        gain = 2.0 * (sensed.rel_pos * diff).sum(-1)
        margin = torch.where(relaxed, self.blocked_margin, self.margin)
        above = torch.where(usable & (slot_j != self.slot[..., None]), gain - margin,
                            torch.full_like(gain, -1.0))
        best_above, best = above.max(-1)
        ok = (best_above > 0) & (self.pend < 0)
        self.prop = torch.where(ok, best, torch.full_like(best, -1))
