"""The formation-stress reward of the thesis, eqs. 3.13-3.17, with its final weights.

  r_i = w_env r_env + w_agent r_stress_i - w_col c_i - w_conn q_iso_i - w_lin u_i^2 - w_ang w_i^2
  r_stress_i = -(1 / Z_i) sum_{j in N_i} ((||p_i - p_j|| - D[rho_i, rho_j]) / d)^2,  Z_i = N - 1
  r_env = mean_i r_stress_i
Where the thesis leaves a count's scope open we take it per robot: c_i is the contact onsets robot i
took part in this step, q_iso_i is 1 when robot i has no neighbour inside r_comm.
"""

from __future__ import annotations

import torch

from swarmform.hil_sim.world import World

W_ENV, W_AGENT, W_COL, W_CONN, W_LIN, W_ANG = 1.0, 0.5, 0.2, 0.5, 0.10, 0.05


def stress(world: World) -> torch.Tensor:
    """(E, N) per-agent stress reward r_stress_i (<= 0) on the current positions."""
    diff = world.pos[:, None, :, :] - world.pos[:, :, None, :]
    r = torch.sqrt((diff**2).sum(-1))
    mask = world.sense().mask.to(r.dtype)
    return -(mask * ((r - world.d_pair) / world.cfg.d) ** 2).sum(-1) / (world.n - 1)


def reward(world: World, action: torch.Tensor) -> torch.Tensor:
    """(E, N) reward of the step just taken (call after world.step(action))."""
    s = stress(world)
    isolated = (~world.sense().mask.any(-1)).to(s.dtype)
    a = action.clamp(-1, 1).to(s.dtype)
    return (W_ENV * s.mean(-1, keepdim=True) + W_AGENT * s
            - W_COL * world.robot_onsets().to(s.dtype) - W_CONN * isolated
            - W_LIN * a[..., 0] ** 2 - W_ANG * a[..., 1] ** 2)
