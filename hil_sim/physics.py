"""Batched physics of BENCHMARK.md: unicycle step, contacts, and the exact push-apart pass.

All functions take tensors with leading episode axis E and robot axis N and work on any device.
"""

from __future__ import annotations

import math

import torch

from swarmform.spec.world import DEFAULT, WorldConfig


def wrap(angle: torch.Tensor) -> torch.Tensor:
    """Wrap to (-pi, pi] (pi stays pi, -pi becomes pi)."""
    two_pi = 2 * math.pi
    out = math.pi - torch.remainder(math.pi - angle, two_pi)
    return torch.where(out <= -math.pi, out + two_pi, out)  # remainder may round up to 2 pi


def unicycle(pos: torch.Tensor, heading: torch.Tensor, action: torch.Tensor,
             cfg: WorldConfig = DEFAULT) -> tuple[torch.Tensor, torch.Tensor]:
    """Heading first, then move along the new heading; actions are clipped to [-1, 1]."""
    a = action.clamp(-1.0, 1.0)
    heading = wrap(heading + a[..., 1] * cfg.dtheta_max)
    step = (a[..., 0] * cfg.step_len).unsqueeze(-1)
    pos = pos + step * torch.stack([torch.cos(heading), torch.sin(heading)], dim=-1)
    return pos, heading


def pair_index(n: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """All pairs i < j in index order (i major), the order of the push-apart pass."""
    iu = torch.triu_indices(n, n, offset=1, device=device)
    return iu[0], iu[1]


def pair_distances(pos: torch.Tensor, pi: torch.Tensor, pj: torch.Tensor) -> torch.Tensor:
    x, y = pos[..., 0], pos[..., 1]
    dx, dy = x[:, pj] - x[:, pi], y[:, pj] - y[:, pi]
    return torch.sqrt(dx * dx + dy * dy)


def _sequential_pass(pos: torch.Tensor, cand: torch.Tensor, pi: torch.Tensor, pj: torch.Tensor,
                     dist_c: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The index-order pass over the candidate pairs of each episode, episodes in parallel.

    Round r handles the r-th candidate pair of every episode, so pairs of one episode are visited
    in exactly the order i < j of the sequential definition.  Returns positions and, per robot,
    the total length it was pushed (used to prove no skipped pair could have overlapped).
    """
    e_count, n, _ = pos.shape
    out = pos.clone()
    moved = torch.zeros(e_count, n, dtype=pos.dtype, device=pos.device)
    counts = cand.sum(1)
    rounds = int(counts.max()) if e_count else 0
    if rounds == 0:
        return out, moved
    npairs = cand.shape[1]
    ids = torch.arange(npairs, device=pos.device).expand(e_count, npairs)
    order = torch.where(cand, ids, npairs).sort(dim=1).values[:, :rounds]
    ep = torch.arange(e_count, device=pos.device)
    for r in range(rounds):
        live = r < counts
        pid = order[:, r].clamp(max=npairs - 1)
        i, j = pi[pid], pj[pid]
        diff = out[ep, j] - out[ep, i]
        dist = torch.sqrt((diff**2).sum(-1))
        push = live & (dist < dist_c)
        if not bool(push.any()):
            continue
        # coincident centres have no line between them: push along +x, deterministically
        coincident = dist <= 0
        unit = torch.where(coincident.unsqueeze(-1), torch.tensor([1.0, 0.0], dtype=pos.dtype,
                           device=pos.device), diff / dist.clamp(min=1e-300).unsqueeze(-1))
        half = torch.where(push, (dist_c - dist) / 2, torch.zeros_like(dist))
        shift = half.unsqueeze(-1) * unit
        out[ep, i] -= shift
        out[ep, j] += shift
        moved[ep, i] += half
        moved[ep, j] += half
    return out, moved


def push_apart(pos: torch.Tensor, cfg: WorldConfig = DEFAULT, pre_dist: torch.Tensor | None = None,
               slack: float = 0.004) -> torch.Tensor:
    """One pass in index order over all pairs, pushing every overlapping pair to contact distance.

    Exactly the sequential definition, but only pairs that could overlap during the pass are
    visited: those closer than contact + slack before it.  Afterwards a skipped pair (i, j) is
    proven untouchable when its starting gap exceeds the total push lengths of i and j; where that
    proof fails the episode is redone with a wider slack (in the limit, every pair).
    """
    n = pos.shape[1]
    pi, pj = pair_index(n, pos.device)
    dist_c = cfg.contact_dist
    if pre_dist is None:
        pre_dist = pair_distances(pos, pi, pj)
    out = pos.clone()
    todo = torch.arange(pos.shape[0], device=pos.device)
    slack_e = torch.full((pos.shape[0],), slack, dtype=pos.dtype, device=pos.device)
    while len(todo):
        pre = pre_dist[todo]
        cand = pre < dist_c + slack_e[todo, None]
        res, moved = _sequential_pass(pos[todo], cand, pi, pj, dist_c)
        reach = moved[:, pi] + moved[:, pj]
        unsafe = (~cand & (pre - reach < dist_c)).any(1)
        ok = ~unsafe
        out[todo[ok]] = res[ok]
        if not bool(unsafe.any()):
            break
        todo = todo[unsafe]
        slack_e[todo] = 2 * slack_e[todo] + 2 * moved[unsafe].max(1).values
        if bool((slack_e[todo] > 1e3).any()):  # pragma: no cover - every pair is a candidate long before
            raise RuntimeError("push_apart did not settle")
    return out


def push_apart_fast(pos: torch.Tensor, cfg: WorldConfig = DEFAULT,
                    pre_dist: torch.Tensor | None = None) -> torch.Tensor:
    """push_apart, by the compiled plain loop (hil_sim/native) where it is built: the same bits, and
    no host sync per round.  Falls back to the torch pass (another device or dtype, no compiler)."""
    from .native import load

    lib = load() if pos.device.type == "cpu" and pos.dtype == torch.float64 else None
    if lib is None:
        return push_apart(pos, cfg, pre_dist=pre_dist)
    out = pos.detach().clone(memory_format=torch.contiguous_format)
    lib.swarmform_push_apart(out.data_ptr(), out.shape[0], out.shape[1], cfg.contact_dist)
    return out


def contacts(pre_dist: torch.Tensor, cfg: WorldConfig = DEFAULT) -> torch.Tensor:
    """(E, P) pairs in contact: closer than the body diameter, measured before the push-apart."""
    return pre_dist < cfg.contact_dist
