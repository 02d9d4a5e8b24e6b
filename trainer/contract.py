"""The observation contract in torch: robot i's node and edge features, built from the one table
in spec/features.py (its sizes, scales and order).

The firmware's C observation builder (firmware/core/obs.c) is tested against `build_node` /
`build_edges` below (tests/test_obs.py).

Shapes: node inputs have a leading batch shape B (E x N in training, () on a board); neighbour
inputs have an extra neighbour axis K before their feature axis.  Features are divided by their
scale, so every entry is O(1).
"""

from __future__ import annotations

import torch

from swarmform.hil_sim.sensing import nearest_first
from swarmform.spec.features import (
    A_MAX,
    EDGE_FEATURES,
    K_MAX,
    NEAR_DIST,
    NODE_FEATURES,
    RISK_NEAR_CAP,
    TARGET_CLIP,
)
from swarmform.spec.world import DEFAULT

_V, _D, _R = DEFAULT.v_max, DEFAULT.d, DEFAULT.r_comm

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
