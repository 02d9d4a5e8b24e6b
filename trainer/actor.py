"""The GAT+GRU actor: one set of weights, two forms.

  batched  forward(node, edge, mask, h)  E x N robots with dense masked attention (training)
  per-board  stage_a / stage_b / stage_c  what one robot computes, cut at the two message
             exchanges; the per-board code in C (firmware/core) mirrors these three functions.

One tick of robot i:
  (a) h0 = enc(x_i);                 message m0_i = W1 h0           -> radio (+ z_i, v_i, slot)
  (b) h1 = elu(m0_i + sum_j a_ji (m0_j + U1 e_ji))                  a_ji = softmax_j(score)
                                     message m1_i = W2 h1           -> radio
  (c) h2 = elu(m1_i + sum_j a'_ji (m1_j + U2 e_ji)); g = GRU(h2, g); mu = head(g)
  score_ji = leaky_relu(a_dst . m_i + a_src . m_j + a_edge . (U e_ji), ATTENTION_SLOPE), masked to
  neighbours.
Sending W h rather than h puts the H x H product on the sender, once, instead of on every receiver.
The receiver computes the same thing folded (EdgeGAT.receive): sum_j a_ji U e_ji = U (sum_j a_ji e_ji)
and a_edge . (U e_ji) = (U^T a_edge) . e_ji, so U is applied once per layer, not once per neighbour.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from swarmform.spec.features import EDGE_DIM, HIDDEN, NODE_DIM

from .contract import with_age

ARCH = "gat2-gru"
# The attention scores' leaky_relu slope below zero, defined once: the exporter's ONNX graph and
# Python reference read it here, and `python -m swarmform.generated` writes it (and its Q15
# form) into firmware/core/nn/nn_consts.h for the C kernels.
ATTENTION_SLOPE = 0.2


class EdgeGAT(nn.Module):
    """One edge-aware attention layer, split into the sender's part and the receiver's part."""

    def __init__(self, hidden: int, edge_dim: int):
        super().__init__()
        self.w = nn.Linear(hidden, hidden)  # sender: message = w(h)
        self.u = nn.Linear(edge_dim, hidden, bias=False)  # receiver: edge projection
        self.a_dst = nn.Parameter(torch.randn(hidden) / math.sqrt(hidden))
        self.a_src = nn.Parameter(torch.randn(hidden) / math.sqrt(hidden))
        self.a_edge = nn.Parameter(torch.randn(hidden) / math.sqrt(hidden))

    def message(self, h: torch.Tensor) -> torch.Tensor:
        return self.w(h)

    def receive(self, m_own: torch.Tensor, m_nbr: torch.Tensor, edge: torch.Tensor,
                mask: torch.Tensor) -> torch.Tensor:
        """m_own (B, H); m_nbr (B, K, H); edge (B, K, E); mask (B, K) -> (B, H)."""
        u_a = self.u.weight.t() @ self.a_edge  # a_edge . (U e) = (U^T a_edge) . e
        score = F.leaky_relu((m_own * self.a_dst).sum(-1, keepdim=True) + (m_nbr * self.a_src).sum(-1)
                             + edge @ u_a, ATTENTION_SLOPE)
        score = score.masked_fill(~mask, -1e30)
        alpha = torch.softmax(score, dim=-1) * mask.to(score.dtype)  # a robot alone attends to no one
        a = alpha.unsqueeze(-1)
        # sum_j alpha_j (m_j + U e_j) = sum_j alpha_j m_j + U (sum_j alpha_j e_j)
        return F.elu(m_own + (a * m_nbr).sum(-2) + self.u((a * edge).sum(-2)))


class Actor(nn.Module):
    def __init__(self, hidden: int = HIDDEN, node_dim: int = NODE_DIM, edge_dim: int = EDGE_DIM):
        super().__init__()
        self.hidden, self.node_dim, self.edge_dim = hidden, node_dim, edge_dim
        self.enc1 = nn.Linear(node_dim, hidden)
        self.enc2 = nn.Linear(hidden, hidden)
        self.gat1 = EdgeGAT(hidden, edge_dim)
        self.gat2 = EdgeGAT(hidden, edge_dim)
        self.gru = nn.GRUCell(hidden, hidden)
        self.head = nn.Linear(hidden, 2)
        self.log_std = nn.Parameter(torch.full((2,), -1.0))
        nn.init.zeros_(self.head.bias)
        with torch.no_grad():
            self.head.weight.mul_(0.1)

    # ---- per-board stages --------------------------------------------------------------------
    def stage_a(self, node: torch.Tensor) -> torch.Tensor:
        """Own features -> layer-0 message m0 (B, H)."""
        h0 = F.elu(self.enc2(F.elu(self.enc1(node))))
        return self.gat1.message(h0)

    def stage_b(self, m0_own, m0_nbr, edge, mask) -> torch.Tensor:
        """Neighbours' layer-0 messages -> layer-1 message m1 (B, H)."""
        return self.gat2.message(self.gat1.receive(m0_own, m0_nbr, edge, mask))

    def stage_c(self, m1_own, m1_nbr, edge, mask, h) -> tuple[torch.Tensor, torch.Tensor]:
        """Neighbours' layer-1 messages and own GRU state -> (action mean mu (B, 2), new state)."""
        h2 = self.gat2.receive(m1_own, m1_nbr, edge, mask)
        lead = h2.shape[:-1]
        h = self.gru(h2.reshape(-1, self.hidden), h.reshape(-1, self.hidden)).reshape(*lead, self.hidden)
        return self.head(h), h

    # ---- batched form: the same stages with the neighbour axis over the whole team -------------
    def forward(self, node, edge, mask, h, copies=None) -> tuple[torch.Tensor, torch.Tensor]:
        """node (E, N, Fn); edge (E, N, N, Fe) [i, j]; mask (E, N, N); h (E, N, H) -> mu, h'.

        copies (trainer.held_copies.HeldCopies): with a radio, the copy of each neighbour's messages
        each robot holds (and their ages, which stage c's edges carry); None: every message arrives fresh."""
        n = node.shape[1]
        m0 = self.stage_a(node)
        if copies is None:
            m1 = self.stage_b(m0, m0[:, None, :, :].expand(-1, n, -1, -1), edge, mask)
            return self.stage_c(m1, m1[:, None, :, :].expand(-1, n, -1, -1), edge, mask, h)
        m1 = self.stage_b(m0, copies.received(0, m0), edge, mask)
        edge1 = with_age(edge, copies.age1, copies.mask1)
        return self.stage_c(m1, copies.received(1, m1), edge1, copies.mask1, h)

    def initial_state(self, e_count: int, n: int) -> torch.Tensor:
        return torch.zeros(e_count, n, self.hidden)

    def macs(self, k: int) -> int:
        """Multiply-accumulates of one robot's tick with k neighbours."""
        h, fn, fe = self.hidden, self.node_dim, self.edge_dim
        enc = fn * h + h * h
        # message; own score; U ebar; per edge: a_src.m, u_a.e, and the weighted sums of m and e
        layer = h * h + h + fe * h + k * (2 * h + 2 * fe)
        gru = 3 * (h * h + h * h)
        return enc + 2 * layer + gru + 2 * h

    @property
    def message_sizes(self) -> tuple[int, int]:
        """Floats per radio message at exchange 0 and 1 (layer-0 also carries z, v, slot)."""
        return self.hidden, self.hidden
