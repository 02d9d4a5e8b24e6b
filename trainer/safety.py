"""The safety layer: the last step on a board before its ACTION, batched (firmware/core/safety.c is
the same filter on one board; the tests hold the C to this file).

A robot's command (u, w) moves it, in its own body frame, to s = u L (cos w dtheta, sin w dtheta)
(the unicycle of BENCHMARK.md: turn first, then move L = v_max dt at most).  From what it senses
alone (neighbours' relative positions p_j), the filter keeps the command when it is safe and
otherwise takes the nearest safe one of a fixed set of candidates:

  safe    for every sensed neighbour j:  |p_j - s| >= R             when |p_j| >= R,
                                          p_j . s <= 0                 when |p_j| <  R,
          R = contact distance + STEP_SHARE L.  Two robots already inside R never close in (the dot
          products of both sides add up).  With STEP_SHARE = 1 two robots that both keep this never
          touch at all (each keeps R from where the other is, and the other moves at most L); with
          the default 1/2 they touch only when both drive straight at each other at full speed, and
          a robot may pass through a gap a contact distance + L wide instead of + 2 L.  Measured
          (docs/on-the-floor.md): at 1 no contact, but N = 21 at 20 % loss lost 0.023 of
          succ@0.25d; at 1/2 coll/N 0.03-0.06 and at most 0.004 lost.  Turning on the spot (u = 0)
          is always safe, so a safe candidate always exists.
  nearest the candidate (u_k, w_k) of least (u_k - u)^2 + TURN_COST (w_k - w)^2, the first of a tie
          in candidate order: the command's own turn with u in U_GRID, then every turn of W_GRID
          with every u of U_GRID.

No message is used, so the filter works the same on a lossy radio, and a robot that lost every
message still does not drive into what it sees.
"""

from __future__ import annotations

import torch

from swarmform.hil_sim.physics import unicycle
from swarmform.hil_sim.sensing import Sensing
from swarmform.spec.world import DEFAULT, WorldConfig

U_GRID = (1.0, 0.75, 0.5, 0.25, 0.0, -0.25, -0.5)  # forward commands a candidate may take
W_GRID = (-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0)  # turns
TURN_COST = 0.05  # weight of a change of turn against a change of speed (turning is cheap)
CHECK_RANGE = 0.060  # neighbours farther than this cannot be reached in one step (> R + 2 L)
STEP_SHARE = 0.5  # of a step a neighbour is assumed to close in (1: no contact whatever both do)


def safe_radius(cfg: WorldConfig = DEFAULT) -> float:
    """R: the keep-out radius around every sensed neighbour (metres)."""
    return cfg.contact_dist + STEP_SHARE * cfg.step_len


def candidates(action: torch.Tensor) -> torch.Tensor:
    """(..., C, 2) the candidates for each (..., 2) command, in order: its own turn at every u of
    U_GRID, then every turn of W_GRID at every u."""
    w = action[..., 1:2]
    ug = torch.tensor(U_GRID, dtype=action.dtype)
    wg = torch.tensor(W_GRID, dtype=action.dtype)
    own_w = torch.stack([ug.expand(*w.shape[:-1], -1), w.expand(*w.shape[:-1], len(U_GRID))], -1)
    grid = torch.stack(torch.meshgrid(wg, ug, indexing="ij"), -1).reshape(-1, 2).flip(-1)  # (u, w) rows
    return torch.cat([own_w, grid.expand(*action.shape[:-1], -1, -1)], -2)


NEAR_MAX = 12  # neighbours that fit inside CHECK_RANGE of a robot without touching (two hex rings)


def _safe(s: torch.Tensor, p: torch.Tensor, valid: torch.Tensor, r: float) -> torch.Tensor:
    """(..., C) whether each displacement s (..., C, 2) is safe from neighbours p (..., K, 2)."""
    rng2 = (p * p).sum(-1)[..., None, :]  # (..., 1, K)
    d = p[..., None, :, :] - s[..., :, None, :]
    ok_out = (d * d).sum(-1) >= r * r
    ok_in = (p[..., None, :, :] * s[..., :, None, :]).sum(-1) <= 0.0
    ok = torch.where(rng2 < r * r, ok_in, ok_out) | ~valid[..., None, :]
    return ok.all(-1)


def _displacement(a: torch.Tensor, cfg: WorldConfig) -> torch.Tensor:
    """The body-frame step of commands a: the world's unicycle from the origin, heading 0."""
    return unicycle(torch.zeros_like(a), torch.zeros_like(a[..., 0]), a, cfg)[0]


def filter_action(action: torch.Tensor, sensed: Sensing, cfg: WorldConfig = DEFAULT) -> torch.Tensor:
    """(E, N, 2) commands -> the nearest safe ones, from (E, N, N) sensing.  Only robots whose own
    command is unsafe search the candidates (most of them, most of the time, keep theirs)."""
    a = action.clamp(-1.0, 1.0)
    k = min(NEAR_MAX, sensed.range.shape[-1])
    rng = torch.where(sensed.mask, sensed.range, torch.full_like(sensed.range, float("inf")))
    dist, idx = rng.topk(k, dim=-1, largest=False)  # the nearest k, nearest first
    valid = dist < CHECK_RANGE
    p = torch.gather(sensed.rel_pos, 2, idx[..., None].expand(-1, -1, -1, 2))  # (E, N, k, 2)
    r = safe_radius(cfg)
    keep = _safe(_displacement(a, cfg)[..., None, :], p, valid, r)[..., 0]  # (E, N)
    if bool(keep.all()):
        return a
    out = a.clone()
    rows = (~keep).nonzero(as_tuple=True)
    cand = candidates(a[rows])  # (M, C, 2)
    safe = _safe(_displacement(cand, cfg), p[rows], valid[rows], r)
    du, dw = cand[..., 0] - a[rows][:, None, 0], cand[..., 1] - a[rows][:, None, 1]
    cost = torch.where(safe, du * du + TURN_COST * dw * dw, torch.full_like(du, float("inf")))
    best = cost.argmin(-1)  # the first of a tie
    out[rows] = cand[torch.arange(len(best)), best]
    return out


def apply(world, action: torch.Tensor) -> torch.Tensor:
    """The world's robots' safety layers on (E, N, 2) commands: the filtered ones, and
    world.robot_state["safety_changed"] counting, per robot, the ticks running its command was
    changed (what trainer/placement.py's blocked flag reads, as board.c's placement reads its board's)."""
    out = filter_action(action, world.sense(), world.cfg)
    changed = (out != action.clamp(-1.0, 1.0)).any(-1)
    count = world.robot_state.get("safety_changed", torch.zeros(changed.shape, dtype=torch.long))
    world.robot_state["safety_changed"] = torch.where(changed, count + 1, torch.zeros_like(count))
    return out


class SafePolicy:
    """A policy of the benchmark protocol with the safety layer after it."""

    def __init__(self, policy):
        self.policy = policy
        self.name = getattr(policy, "name", "policy") + "+safety"

    def reset(self, world) -> None:
        self.policy.reset(world)

    def act(self, world) -> torch.Tensor:
        return apply(world, self.policy.act(world))

    def run_free(self, template, seed: int, proto):
        return self.policy.run_free(template, seed, proto, safety=True)
