"""The observation contract's table: what robot i's policy sees, defined once.

Every feature is something robot i measures itself (odometry, its previous command, its latent
code), computes itself (where its slot's point is, by the placement the team agrees on over the radio:
trainer/placement.py) or senses of / receives from a neighbour j inside r_comm; nothing global, and
nothing sized by the team: one model serves every N up to the wire's TEAM_MAX.  Torch-free, so
every room reads the sizes from here: the trainer builds the features from it (trainer/contract.py),
the exporter writes it into `policy_contract.h` (trainer/contract_c.py), the firmware's C
observation builder is tested against the trainer's, and a checkpoint records CONTRACT_VERSION:
change a row and bump the version.
"""

from __future__ import annotations

from dataclasses import dataclass

from .limits import LATENT_DIM
from .world import DEFAULT

# v2: the msg_age edge feature (delay-tolerant messages); v3: the role one-hot over 32 slots gives
# way to the slot's point in the robot's own frame (target), so no model is bound to a team size
CONTRACT_VERSION = 3  # a model serves any team up to the wire's TEAM_MAX (spec.limits)
K_MAX = 16  # most neighbours a board processes; beyond it the nearest K_MAX are kept
# The oldest neighbour message a board still uses, in ticks (its own tick minus the tick the sender
# computed it at).  3 ticks = 300 ms: a neighbour moves at most 15 mm meanwhile, a third of the
# spacing d, and its pose comes from fresh sensing anyway; what goes stale is its velocity and
# hidden features, and the shipped v1 actor fed every message 1, 2 or 3 ticks old still formed
# every N = 10 shape.  Older messages are dropped (the neighbour is masked for that layer).
A_MAX = 3
# The actor's hidden size: the length of every neighbour message (trainer/actor.py's default, the
# shipped models' size: models/n10.md, n21.md, n28.md) and the design point of the link figures
# (spec/link_timing.py).  A model records its own; the wire carries up to MSG_MAX_ELEMS.
HIDDEN = 32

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
    Feature("target", 2, _D,
            "own slot's point in the body frame (trainer/placement.py), clipped to length 2 d"),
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


def table_rows(table) -> list[tuple[str, int, int, float, str]]:
    """(name, offset, size, scale, doc) rows, the form the exporter writes into C."""
    rows, off = [], 0
    for f in table:
        rows.append((f.name, off, f.size, f.scale, f.doc))
        off += f.size
    return rows
