"""The observation contract: what robot i's policy sees, defined once, as a table.

Every feature is something robot i measures itself (odometry, its previous command, its latent
code), computes itself (where its slot's point is, by the frame the team agrees on over the radio:
trainer/frame.py) or senses of / receives from a neighbour j inside r_comm; nothing global, and
nothing sized by the team: one model serves every N up to the wire's TEAM_MAX.  The
exporter writes these tables into `policy_model.h`, the firmware's C observation builder is tested
against `build_node` / `build_edges` below, and a checkpoint records CONTRACT_VERSION: change a
row and bump the version.

Shapes: node inputs have a leading batch shape B (E x N in training, () on a board); neighbour
inputs have an extra neighbour axis K before their feature axis.  Features are divided by their
scale, so every entry is O(1).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from swarmform.hil_sim.config import DEFAULT
from swarmform.hil_sim.limits import LATENT_DIM
from swarmform.hil_sim.sensing import nearest_first

# v2: the msg_age edge feature (delay-tolerant messages); v3: the role one-hot over 32 slots gives
# way to the slot's point in the robot's own frame (target), so no model is bound to a team size
CONTRACT_VERSION = 3  # a model serves any team up to the wire's TEAM_MAX (hil_sim.limits)
K_MAX = 16  # most neighbours a board processes; beyond it the nearest K_MAX are kept
# The oldest neighbour message a board still uses, in ticks (its own tick minus the tick the sender
# computed it at).  3 ticks = 300 ms: a neighbour moves at most 15 mm meanwhile, a third of the
# spacing d, and its pose comes from fresh sensing anyway; what goes stale is its velocity and
# hidden features, and the shipped v1 actor fed every message 1, 2 or 3 ticks old still formed
# every N = 10 shape.  Older messages are dropped (the neighbour is masked for that layer).
A_MAX = 3

_V, _D, _R = DEFAULT.v_max, DEFAULT.d, DEFAULT.r_comm
NEAR_DIST = 1.5 * DEFAULT.contact_dist  # "about to touch": within half a body diameter of contact
RISK_NEAR_CAP = 4.0  # risk_near counts at most this many close neighbours
TARGET_CLIP = 2.0 * DEFAULT.d  # target is clipped to this length: fine where it matters, near the point


@dataclass(frozen=True)
class Feature:
    name: str
    size: int
    scale: float  # the raw value is divided by this
    doc: str


NODE_FEATURES: tuple[Feature, ...] = (
    Feature("vel_body", 2, _V, "own velocity over the last step in the body frame (x forward, y left)"),
    Feature("nn_dist", 1, _D, "distance to the nearest neighbour; r_comm when alone"),
    Feature("risk_near", 1, RISK_NEAR_CAP, "neighbours closer than 1.5 x contact distance, capped at 4"),
    Feature("risk_front", 1, 1.0, "max over neighbours ahead (x > 0) of clip((1.5c - r) / 0.5c, 0, 1)"),
    Feature("stuck", 1, 1.0, "clip(|u_prev| - |v| / v_max, 0, 1): commanded but not moving"),
    Feature("prev_action", 2, 1.0, "own previous command (u, w), clipped to [-1, 1]"),
    Feature("degree", 1, float(K_MAX), "neighbours processed (at most K_MAX)"),
    Feature("z", LATENT_DIM, 1.0, "own latent code z_i ~ N(0, I)"),
    Feature("target", 2, _D, "own slot's point in the body frame (trainer/frame.py), clipped to length 2 d"),
    Feature("target_far", 1, _R, "distance to own slot's point, clipped to r_comm"),
)

EDGE_FEATURES: tuple[Feature, ...] = (
    Feature("rel_pos", 2, _R, "p_j - p_i in i's body frame"),
    Feature("dist", 1, _D, "||p_j - p_i||"),
    Feature("bearing", 2, 1.0, "(sin, cos) of the bearing of j in i's body frame"),
    Feature("rel_heading", 2, 1.0, "(sin, cos) of theta_j - theta_i"),
    Feature("rel_vel", 2, _V, "v_j - v_i in i's body frame (v_j received from j, rotated by rel_heading)"),
    Feature("z_src", LATENT_DIM, 1.0, "neighbour's latent code z_j (received)"),
    Feature("d_des", 1, _D, "desired distance D[rho_j, rho_i]"),
    Feature("dist_err", 1, _D, "dist - d_des, the spring error"),
    Feature("spring", 2, _D, "(dist - d_des) x unit vector to j: the thesis' spring term"),
    Feature("spring_w", 2, _D, "spring x (d / max(d_des, d))^2: short target edges weigh more"),
    Feature("msg_age", 1, float(A_MAX), "age in ticks of the message this layer uses (0..A_MAX): "
            "own tick minus the tick the sender computed it at; layer 0's (with z_j, v_j) in stage b, "
            "layer 1's in stage c"),
)

NODE_DIM = sum(f.size for f in NODE_FEATURES)
EDGE_DIM = sum(f.size for f in EDGE_FEATURES)


def _assemble(table, values: dict[str, torch.Tensor]) -> torch.Tensor:
    parts = []
    for f in table:
        v = values[f.name]
        if v.shape[-1] != f.size:
            raise ValueError(f"feature {f.name!r}: size {v.shape[-1]}, contract says {f.size}")
        parts.append(v / f.scale)
    return torch.cat(parts, dim=-1)


def keep_nearest(mask: torch.Tensor, dist: torch.Tensor, k_max: int = K_MAX) -> torch.Tensor:
    """Restrict a neighbour mask (..., K) to its k_max nearest entries: hil_sim.sensing.nearest_first's
    rule (ties to the lower index), kept in place as a mask."""
    if mask.shape[-1] <= k_max:
        return mask
    idx, _ = nearest_first(mask, dist, k_max)
    keep = torch.zeros_like(mask).scatter(-1, idx, True)
    return mask & keep


def clip_target(target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(target clipped to TARGET_CLIP, its length clipped to r_comm), both in metres (..., 2), (...)."""
    far = torch.sqrt((target**2).sum(-1))
    shrink = TARGET_CLIP / far.clamp(min=TARGET_CLIP)
    return target * shrink.unsqueeze(-1), far.clamp(max=_R)


def build_node(vel_body, prev_action, z, target, mask, dist, rel_pos) -> torch.Tensor:
    """Node features (B, NODE_DIM).

    vel_body (B, 2) m/s; prev_action (B, 2); z (B, LATENT_DIM); target (B, 2) m, own slot's point in the
    body frame; and over the K processed neighbours: mask (B, K) bool, dist (B, K) m, rel_pos (B, K, 2)
    m in the body frame.
    """
    if mask.shape[-1] == 0:  # no neighbour slots at all: one masked slot gives the same features
        mask, dist = mask.new_zeros(*mask.shape[:-1], 1), dist.new_zeros(*dist.shape[:-1], 1)
        rel_pos = rel_pos.new_zeros(*rel_pos.shape[:-2], 1, 2)
    prev_action = prev_action.clamp(-1.0, 1.0)
    m = mask.to(dist.dtype)
    far = torch.full_like(dist, _R)
    nn = torch.where(mask, dist, far).min(-1).values.clamp(max=_R)
    near = ((dist < NEAR_DIST) & mask).to(dist.dtype).sum(-1).clamp(max=RISK_NEAR_CAP)
    c = DEFAULT.contact_dist
    ahead = mask & (rel_pos[..., 0] > 0)
    front = torch.where(ahead, ((NEAR_DIST - dist) / (0.5 * c)).clamp(0, 1), torch.zeros_like(dist))
    speed = torch.sqrt((vel_body**2).sum(-1))
    stuck = (prev_action[..., 0].abs() - speed / _V).clamp(0, 1)
    near_t, far_t = clip_target(target.to(dist.dtype))
    return _assemble(NODE_FEATURES, {
        "vel_body": vel_body, "nn_dist": nn.unsqueeze(-1), "risk_near": near.unsqueeze(-1),
        "risk_front": front.max(-1).values.unsqueeze(-1), "stuck": stuck.unsqueeze(-1),
        "prev_action": prev_action, "degree": m.sum(-1, keepdim=True), "z": z, "target": near_t,
        "target_far": far_t.unsqueeze(-1)})


def build_edges(mask, rel_pos, rel_heading, vel_body, nbr_vel_body, nbr_z, d_des,
                msg_age=None) -> torch.Tensor:
    """Edge features (B, K, EDGE_DIM) of j -> i, zero where mask is False.

    rel_pos (B, K, 2) and rel_heading (B, K) as sensed by i; vel_body (B, 2) own; nbr_vel_body
    (B, K, 2) and nbr_z (B, K, LATENT_DIM) as received from j (in j's body frame); d_des (B, K) metres;
    msg_age (B, K) ticks, the age of the layer-0 message v_j came in (None: every message fresh).
    Stage c sees the age of its layer-1 message instead: with_age(edge, age1).
    """
    dist = torch.sqrt((rel_pos**2).sum(-1))
    safe = dist.clamp(min=1e-9)
    bearing = torch.stack([rel_pos[..., 1] / safe, rel_pos[..., 0] / safe], -1)
    ch, sh = torch.cos(rel_heading), torch.sin(rel_heading)
    err = (dist - d_des).unsqueeze(-1)
    spring = err * rel_pos / safe.unsqueeze(-1)
    weight = (_D / d_des.clamp(min=_D)) ** 2
    vj = torch.stack([ch * nbr_vel_body[..., 0] - sh * nbr_vel_body[..., 1],
                      sh * nbr_vel_body[..., 0] + ch * nbr_vel_body[..., 1]], -1)
    e = _assemble(EDGE_FEATURES, {
        "rel_pos": rel_pos, "dist": dist.unsqueeze(-1), "bearing": bearing,
        "rel_heading": torch.stack([sh, ch], -1), "rel_vel": vj - vel_body.unsqueeze(-2),
        "z_src": nbr_z, "d_des": d_des.unsqueeze(-1), "dist_err": (dist - d_des).unsqueeze(-1),
        "spring": spring, "spring_w": spring * weight.unsqueeze(-1),
        "msg_age": (torch.zeros_like(dist) if msg_age is None else msg_age.to(dist.dtype)).unsqueeze(-1)})
    return e * mask.unsqueeze(-1).to(e.dtype)


_AGE = sum(f.size for f in EDGE_FEATURES[:-1])  # msg_age is the last edge feature
assert EDGE_FEATURES[-1].name == "msg_age"


def with_age(edge: torch.Tensor, age: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The same edges with the msg_age feature set to `age` (..., K) ticks where mask holds (stage
    c's edges: its layer-1 message can be older or newer than the layer-0 one stage b used)."""
    a = (age.to(edge.dtype) / A_MAX) * mask.to(edge.dtype)
    return torch.cat([edge[..., :_AGE], a.unsqueeze(-1)], dim=-1)


def table_rows(table) -> list[tuple[str, int, int, float, str]]:
    """(name, offset, size, scale, doc) rows, the form the exporter writes into C."""
    rows, off = [], 0
    for f in table:
        rows.append((f.name, off, f.size, f.scale, f.doc))
        off += f.size
    return rows
