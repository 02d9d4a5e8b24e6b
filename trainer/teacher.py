"""The local spring controller of the thesis (eqs. 3.4-3.8), the teacher of behaviour cloning.

Robot i reads only what it may know: the sensed relative positions of its neighbours (in its own
body frame), their slots (received by message) and its own, and the shape's distance matrix.
Working in the body frame means theta_des - theta_i is simply the bearing of the force.
"""

from __future__ import annotations

import math

import torch

from swarmform.hil_sim.sensing import Sensing
from swarmform.spec.world import DEFAULT, WorldConfig

SPRING_K = 1.0  # k of eq. 3.5
F_NORM_FACTOR = 0.05  # F_norm = 0.05 d in eq. 3.8


def spring_action(sensed: Sensing, d_pair: torch.Tensor, cfg: WorldConfig = DEFAULT,
                  k: float = SPRING_K, weight_power: float = 0.0) -> torch.Tensor:
    """(E, N, 2) teacher actions (u, w) from (E, N, N) sensing and desired distances D[rho_i, rho_j].

    weight_power p > 0 scales each spring by (d / max(D_ij, d))^p, so the short edges of the target
    lattice dominate the long ones (p = 0 is the thesis' controller exactly).
    """
    m = sensed.mask.to(sensed.rel_pos.dtype)
    r = sensed.range
    if weight_power:
        m = m * (cfg.d / d_pair.clamp(min=cfg.d)) ** weight_power
    err = k * (r - d_pair) * m  # eq. 3.5: pull when too far, push when too close
    safe = r.clamp(min=1e-12)
    # per component, summed over neighbours j (the last axis): the body-frame force
    fx = (err * (sensed.rel_pos[..., 0] / safe)).sum(-1)
    fy = (err * (sensed.rel_pos[..., 1] / safe)).sum(-1)
    return force_to_action(torch.stack([fx, fy], -1), cfg)


def force_to_action(force_body: torch.Tensor, cfg: WorldConfig = DEFAULT) -> torch.Tensor:
    """Eqs. 3.6-3.8 with the force already in the robot's body frame."""
    angle = torch.atan2(force_body[..., 1], force_body[..., 0])  # wrap(theta_des - theta_i)
    w = (angle / cfg.dtheta_max).clamp(-1.0, 1.0)
    mag = torch.sqrt((force_body**2).sum(-1))
    u = (mag / (F_NORM_FACTOR * cfg.d)).clamp(0.0, 1.0) * torch.cos(angle).clamp(min=0.0)
    return torch.stack([u, w], dim=-1)


def spring_action_one(neighbours: list[tuple[float, float, float]], cfg: WorldConfig = DEFAULT,
                      k: float = SPRING_K, weight_power: float = 0.0) -> tuple[float, float]:
    """Reference for one robot: neighbours as (x_body, y_body, desired distance), plain floats."""
    fx = fy = 0.0
    for x, y, want in neighbours:
        r = math.sqrt(x * x + y * y)
        if r <= 0:
            continue
        g = k * (cfg.d / max(want, cfg.d)) ** weight_power
        fx += g * (r - want) * x / r
        fy += g * (r - want) * y / r
    angle = math.atan2(fy, fx)
    w = min(1.0, max(-1.0, angle / cfg.dtheta_max))
    u = min(1.0, max(0.0, math.sqrt(fx * fx + fy * fy) / (F_NORM_FACTOR * cfg.d))) * max(0.0, math.cos(angle))
    return u, w


PLACEMENT_GAIN = 20.0  # force per metre toward the target point: u saturates beyond 0.1 mm
PLACEMENT_KEEP_OUT = 0.040  # the placement teacher pushes off any neighbour nearer than this (metres)


def placement_action(target: torch.Tensor, sensed: Sensing, cfg: WorldConfig = DEFAULT) -> torch.Tensor:
    """(E, N, 2) actions: drive to the (E, N, 2) body-frame target point (trainer.placement), pushed off
    neighbours nearer than PLACEMENT_KEEP_OUT by a spring of unit stiffness."""
    m = sensed.mask.to(target.dtype)
    r = sensed.range
    push = m * (r - PLACEMENT_KEEP_OUT).clamp(max=0.0)
    unit = sensed.rel_pos / r.clamp(min=1e-12).unsqueeze(-1)
    force = PLACEMENT_GAIN * target + (push.unsqueeze(-1) * unit).sum(2)
    return force_to_action(force, cfg)


#: teacher variants by name: the thesis' springs, the edge-weighted springs, and the shared placement
#: (trainer.placement: placement consensus and slot swaps, then drive to the slot's point)
VARIANTS = {"thesis": 0.0, "weighted": 2.0, "placement": None}
#: the placement variant's name before issue 26 (models trained then record it as their teacher)
_FORMER = {"frame": "placement"}


def teacher_action(world, variant: str) -> torch.Tensor:
    """(E, N, 2) actions of teacher `variant` in `world` now (the label behaviour cloning fits)."""
    variant = _FORMER.get(variant, variant)
    if variant == "placement":
        from .placement import targets
        return placement_action(targets(world), world.sense(), world.cfg)
    if variant not in VARIANTS:
        raise ValueError(f"unknown teacher variant {variant!r}: expected one of {sorted(VARIANTS)}")
    return spring_action(world.sense(), world.d_pair, world.cfg, weight_power=VARIANTS[variant])


class SpringTeacher:
    """The teacher as a policy of the benchmark protocol: act(world) -> (E, N, 2).

    The placement variant drives to the targets of the boards' placement estimator and swap handshake
    (trainer.placement.targets: one per world and tick, shared with a student acting in that world)."""

    def __init__(self, variant: str = "thesis"):
        variant = _FORMER.get(variant, variant)
        if variant not in VARIANTS:
            raise ValueError(f"unknown teacher variant {variant!r}: expected one of {sorted(VARIANTS)}")
        self.variant = variant
        self.name = "teacher" if variant == "thesis" else f"teacher-{variant}"

    def reset(self, world) -> None:  # the placement variant's state is the boards', in the world
        pass

    def act(self, world) -> torch.Tensor:
        return teacher_action(world, self.variant)
