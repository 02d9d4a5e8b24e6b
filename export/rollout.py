"""Closed-loop rollouts of the float model in hil_sim's World, seen the way boards see them.

Two users: calibration (activation ranges of every tensor the int8 scheme stores, from the states
the trained policy actually visits) and verify (recorded inputs that torch, onnxruntime and the
C are all fed).  Each tick is cut into the per-board form: B = E x N robots, each with its own
node features, its neighbours padded to K_MAX nearest-first with a mask, and the index of each
neighbour in the batch (what it would receive by radio), exactly as tests/board_reference.py pads them.

Seed ranges: the benchmark evaluates on seeds 0.., training draws from 1_000_000; calibration
uses CALIB_SEED_BASE.. and verify's parity inputs PARITY_SEED_BASE.., so neither is tuned on the
episodes it is judged on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.nn import functional as F

from swarmform.hil_sim.sensing import nearest_first
from swarmform.hil_sim.templates import Template
from swarmform.hil_sim.world import World
from swarmform.spec.features import K_MAX
from swarmform.trainer.actor import ATTENTION_SLOPE, Actor
from swarmform.trainer.observe import Obs, observe

CALIB_SEED_BASE = 2_000_000
PARITY_SEED_BASE = 3_000_000


@dataclass
class BoardBatch:
    """B robots at one tick, per-board form (float32)."""

    node: torch.Tensor  # (B, NODE_DIM)
    edge: torch.Tensor  # (B, K, EDGE_DIM), zero where not mask
    mask: torch.Tensor  # (B, K) bool
    nbr: torch.Tensor  # (B, K) long: batch index of the neighbour in each slot (0 where not mask)
    h: torch.Tensor  # (B, H): GRU state entering the tick

    @property
    def size(self) -> int:
        return self.node.shape[0]

    def gather(self, own: torch.Tensor) -> torch.Tensor:
        """What each robot receives: own[nbr] per slot, zero in empty slots."""
        got = own[self.nbr]
        return got * self.mask.unsqueeze(-1).to(got.dtype)


def per_board(world: World, obs: Obs, h: torch.Tensor, k_max: int = K_MAX) -> BoardBatch:
    """Cut a batched observation into B = E x N boards (h is (E, N, H))."""
    e_count, n = world.episodes, world.n
    order, valid = nearest_first(obs.mask, world.sense().range, k_max)  # as on a board
    k = order.shape[-1]  # min(n, k_max)
    fe = obs.edge.shape[-1]
    edge = torch.gather(obs.edge, 2, order.unsqueeze(-1).expand(-1, -1, -1, fe))
    if k < k_max:  # a team smaller than K_MAX still fills K_MAX slots, the rest empty
        pad = k_max - k
        order = torch.cat([order, torch.zeros(e_count, n, pad, dtype=order.dtype)], -1)
        valid = torch.cat([valid, torch.zeros(e_count, n, pad, dtype=torch.bool)], -1)
        edge = torch.cat([edge, torch.zeros(e_count, n, pad, fe, dtype=edge.dtype)], 2)
    base = (torch.arange(e_count) * n).view(-1, 1, 1)
    nbr = torch.where(valid, order + base, torch.zeros_like(order))
    b = e_count * n
    edge = edge * valid.unsqueeze(-1).to(edge.dtype)
    return BoardBatch(obs.node.reshape(b, -1).float(), edge.reshape(b, k_max, fe).float(),
                      valid.reshape(b, k_max), nbr.reshape(b, k_max), h.reshape(b, -1).float())


@dataclass
class Reference:
    """The trainer's per-board stages on a BoardBatch, exchanging messages inside the batch."""

    m0: torch.Tensor
    m1: torch.Tensor
    action: torch.Tensor  # tanh(mu)
    h_out: torch.Tensor


@torch.no_grad()
def reference_step(actor: Actor, b: BoardBatch) -> Reference:
    m0 = actor.stage_a(b.node)
    m1 = actor.stage_b(m0, b.gather(m0), b.edge, b.mask)
    mu, h = actor.stage_c(m1, b.gather(m1), b.edge, b.mask, b.h)
    return Reference(m0, m1, torch.tanh(mu), h)


# ---- calibration ------------------------------------------------------------------------------
def _gat_trace(layer, m_own, m_nbr, edge, mask, out: dict, tag: str) -> torch.Tensor:
    """EdgeGAT.receive (folded, as the actor and the C), keeping what the int8 scheme stores."""
    u_a = layer.u.weight.t() @ layer.a_edge
    score = ((m_own * layer.a_dst).sum(-1, keepdim=True) + (m_nbr * layer.a_src).sum(-1) + edge @ u_a)
    alpha = torch.softmax(F.leaky_relu(score, ATTENTION_SLOPE).masked_fill(~mask, -1e30), -1)
    a = (alpha * mask.to(score.dtype)).unsqueeze(-1)
    q = layer.u((a * edge).sum(-2))  # U ebar, in the message format
    pre = m_own + (a * m_nbr).sum(-2) + q
    out[f"q_{tag}"] = q
    out[f"score{tag}"] = score[mask]
    out[f"gat{tag}"] = pre
    return F.elu(pre)


@torch.no_grad()
def trace(actor: Actor, b: BoardBatch) -> tuple[dict[str, torch.Tensor], Reference]:
    """Every calibrated tensor point of one tick, and the tick's outputs."""
    t: dict[str, torch.Tensor] = {"node": b.node, "edge": b.edge[b.mask]}
    z1 = actor.enc1(b.node)
    z2 = actor.enc2(F.elu(z1))
    m0 = actor.gat1.w(F.elu(z2))
    h1 = _gat_trace(actor.gat1, m0, b.gather(m0), b.edge, b.mask, t, "1")
    m1 = actor.gat2.w(h1)
    h2 = _gat_trace(actor.gat2, m1, b.gather(m1), b.edge, b.mask, t, "2")
    g = actor.gru
    gi = F.linear(h2, g.weight_ih, g.bias_ih)
    gh = F.linear(b.h, g.weight_hh, g.bias_hh)
    hid = actor.hidden
    (ir, iz, i_n), (hr, hz, hn) = gi.split(hid, -1), gh.split(hid, -1)
    r, z = torch.sigmoid(ir + hr), torch.sigmoid(iz + hz)
    n = torch.tanh(i_n + r * hn)
    h = (1 - z) * n + z * b.h
    mu = actor.head(h)
    t.update(enc1=z1, enc2=z2, m0=m0, m1=m1, gate_r=torch.cat([ir, hr, ir + hr]),
             gate_z=torch.cat([iz, hz, iz + hz]), gate_n=torch.cat([i_n, hn, r * hn, i_n + r * hn]),
             mu=mu)
    return t, Reference(m0, m1, torch.tanh(mu), h)


def ranges_of(t: dict[str, torch.Tensor]) -> dict[str, float]:
    """max |x| per format key (quantize.FORMAT_KEYS) from one trace."""
    top = {k: float(v.abs().max()) if v.numel() else 0.0 for k, v in t.items()}
    return {"node": top["node"], "edge": top["edge"], "enc1": top["enc1"], "enc2": top["enc2"],
            "msg0": max(top["m0"], top["q_1"]), "score1": top["score1"], "gat1": top["gat1"],
            "msg1": max(top["m1"], top["q_2"]), "score2": top["score2"], "gat2": top["gat2"],
            "gate_r": top["gate_r"], "gate_z": top["gate_z"], "gate_n": top["gate_n"], "mu": top["mu"]}


# ---- rollouts ---------------------------------------------------------------------------------
@torch.no_grad()
def rollouts(actor: Actor, n: int, templates: list[Template], episodes: int, seed_base: int,
             horizon: int, every: int = 1):
    """Yield BoardBatch for every `every`-th tick of float closed-loop rollouts.

    `episodes` in total, spread over the templates (at least one each); one seed per template.
    The policy is trainer.policy.ActorPolicy's: a = tanh(mu) of the batched forward.
    """
    per = max(1, math.ceil(episodes / len(templates)))
    for k, tpl in enumerate(templates):
        world = World(n)
        world.reset(tpl, seed=seed_base + k, episodes=per)
        h = actor.initial_state(world.episodes, n)
        for step in range(horizon):
            obs = observe(world)
            if step % every == 0:
                yield per_board(world, obs, h)
            mu, h = actor(obs.node, obs.edge, obs.mask, h)
            world.step(torch.tanh(mu).to(world.dtype))


def calibrate(actor: Actor, n: int, templates: list[Template], episodes: int, horizon: int,
              seed_base: int = CALIB_SEED_BASE) -> dict[str, float]:
    """max |x| of every format key over `episodes` closed-loop episodes of `horizon` ticks."""
    from swarmform.hil_sim.progress import progress

    out: dict[str, float] = {}
    with progress(total=len(templates) * horizon, desc="export calibration", unit="tick") as bar:
        for batch in rollouts(actor, n, templates, episodes, seed_base, horizon):
            for k, v in ranges_of(trace(actor, batch)[0]).items():
                out[k] = max(out.get(k, 0.0), v)
            bar.update(1)
    return out
