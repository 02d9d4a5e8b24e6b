"""What each robot can measure: the communication graph and neighbours' relative pose.

Everything here is dense (E, N, N) with [e, i, j] meaning "robot i's view of robot j"; entries
for non-neighbours are exactly zero, so nothing outside r_comm can leak into a policy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from swarmform.spec.world import DEFAULT, SensorNoise, WorldConfig

from .physics import wrap


@dataclass
class Sensing:
    mask: torch.Tensor  # (E, N, N) bool: j is a neighbour of i (||p_i - p_j|| < r_comm, j != i)
    rel_pos: torch.Tensor  # (E, N, N, 2) p_j - p_i in i's body frame (x forward, y left)
    rel_heading: torch.Tensor  # (E, N, N) wrap(theta_j - theta_i)
    range: torch.Tensor  # (E, N, N) ||rel_pos|| as measured

    @property
    def bearing(self) -> torch.Tensor:
        return torch.atan2(self.rel_pos[..., 1], self.rel_pos[..., 0]) * self.mask


def body_velocity(heading: torch.Tensor, vel: torch.Tensor) -> torch.Tensor:
    """Odometry: the world-frame velocity of the last step in each robot's body frame (x forward)."""
    c, s = torch.cos(heading), torch.sin(heading)
    vx, vy = vel[..., 0], vel[..., 1]
    return torch.stack([c * vx + s * vy, -s * vx + c * vy], -1)


_OTHERS: dict[tuple[int, str], torch.Tensor] = {}  # (N, device) -> (N, N) bool, j != i


def _others(n: int, device) -> torch.Tensor:
    key = (n, str(device))
    if key not in _OTHERS:
        _OTHERS[key] = ~torch.eye(n, dtype=torch.bool, device=device)
    return _OTHERS[key]


def sense(pos: torch.Tensor, heading: torch.Tensor, cfg: WorldConfig = DEFAULT,
          noise: SensorNoise | None = None, generator: torch.Generator | None = None) -> Sensing:
    if noise is None or not noise.enabled:
        fast = _sense_native(pos, heading, cfg)
        if fast is not None:
            return fast
    return sense_torch(pos, heading, cfg, noise, generator)


def _sense_native(pos: torch.Tensor, heading: torch.Tensor, cfg: WorldConfig) -> Sensing | None:
    """sense() without noise by the compiled loop (hil_sim/native/sense.c): the same bits, one pass."""
    from .native import load

    if pos.device.type != "cpu" or pos.dtype != torch.float64 or heading.dtype != torch.float64:
        return None
    lib = load()
    if lib is None:
        return None
    e, n = pos.shape[0], pos.shape[1]
    pos, heading = pos.contiguous(), heading.contiguous()
    c, s = torch.cos(heading), torch.sin(heading)
    mask = torch.empty(e, n, n, dtype=torch.bool)
    rel_pos = torch.empty(e, n, n, 2, dtype=torch.float64)
    rel_heading = torch.empty(e, n, n, dtype=torch.float64)
    rng = torch.empty(e, n, n, dtype=torch.float64)
    lib.swarmform_sense(pos.data_ptr(), heading.data_ptr(), c.data_ptr(), s.data_ptr(), e, n, cfg.r_comm,
                        mask.data_ptr(), rel_pos.data_ptr(), rel_heading.data_ptr(), rng.data_ptr())
    return Sensing(mask, rel_pos, rel_heading, rng)


def sense_torch(pos: torch.Tensor, heading: torch.Tensor, cfg: WorldConfig = DEFAULT,
                noise: SensorNoise | None = None, generator: torch.Generator | None = None) -> Sensing:
    """sense() in torch ops: any device and dtype, and sensing noise."""
    # per component, (E, N, N) each: [e, i, j] = p_j - p_i (no (E, N, N, 2) temporaries to reduce)
    x, y = pos[..., 0], pos[..., 1]
    dx = x[:, None, :] - x[:, :, None]
    dy = y[:, None, :] - y[:, :, None]
    mask = (dx * dx + dy * dy < cfg.r_comm**2) & _others(pos.shape[1], pos.device)
    c = torch.cos(heading).unsqueeze(-1)
    s = torch.sin(heading).unsqueeze(-1)
    bx = c * dx + s * dy
    by = -s * dx + c * dy
    rel_heading = wrap(heading[:, None, :] - heading[:, :, None])
    if noise is not None and noise.enabled:
        rng = torch.sqrt(bx**2 + by**2)
        bearing = torch.atan2(by, bx)

        def gauss(std):
            return std * torch.randn(rng.shape, generator=generator, dtype=pos.dtype, device=pos.device)

        rng = (rng + gauss(noise.range_std)).clamp(min=0.0)
        bearing = bearing + gauss(noise.bearing_std)
        rel_heading = wrap(rel_heading + gauss(noise.heading_std))
        bx, by = rng * torch.cos(bearing), rng * torch.sin(bearing)
    m = mask.to(pos.dtype)
    rel_pos = torch.stack([bx * m, by * m], dim=-1)
    rel_heading = rel_heading * m
    return Sensing(mask, rel_pos, rel_heading, torch.sqrt(bx**2 + by**2) * m)


def nearest_first(mask: torch.Tensor, dist: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The neighbour-selection rule, once for every side: the masked entries of (..., N) nearest
    first, equal distances to the lower index, at most k.  Returns (order, valid), both (..., min(N, k)):
    order[..., r] is the index of the r-th nearest, valid[..., r] whether it is a neighbour at all
    (the valid entries come first).  A SENSE frame lists nearest_first(.., SENSE_MAX), a board keeps
    the K_MAX nearest of those (trainer.contract.keep_nearest, firmware/core/obs.c), which are the
    K_MAX nearest of all since SENSE_MAX >= K_MAX.  dist must be finite where mask is set (the
    world's ranges are); the board's C also drops a non-finite reading."""
    key = torch.where(mask, dist, torch.full_like(dist, math.inf))
    order = torch.argsort(key, dim=-1, stable=True)[..., :k]  # stable: ties keep index order
    return order, torch.gather(mask, -1, order)
