"""A plain per-robot implementation of BENCHMARK.md's world, in Python floats.

Written straight from the text, one robot and one pair at a time, with no vectorisation tricks:
the batched world (hil_sim.world) is tested against it step for step, and bench/world.py uses it
as the baseline of the speed-up.
"""

from __future__ import annotations

import math

from swarmform.spec.world import DEFAULT, WorldConfig


def wrap(a: float) -> float:
    while a > math.pi:
        a -= 2 * math.pi
    while a <= -math.pi:
        a += 2 * math.pi
    return a


def clip(x: float, lo: float = -1.0, hi: float = 1.0) -> float:
    return min(hi, max(lo, x))


class ReferenceWorld:
    """One episode.  pos: list of [x, y]; heading: list of floats."""

    def __init__(self, pos, heading, cfg: WorldConfig = DEFAULT):
        self.cfg = cfg
        self.pos = [[float(x), float(y)] for x, y in pos]
        self.heading = [float(h) for h in heading]
        self.n = len(self.pos)
        self.in_contact: set[tuple[int, int]] = set()
        self.collisions = 0

    def neighbours(self, i: int) -> list[tuple[int, float, float, float]]:
        """(j, x, y, rel_heading) for every j inside r_comm, in i's body frame."""
        out = []
        xi, yi = self.pos[i]
        c, s = math.cos(self.heading[i]), math.sin(self.heading[i])
        for j in range(self.n):
            if j == i:
                continue
            dx, dy = self.pos[j][0] - xi, self.pos[j][1] - yi
            if dx * dx + dy * dy < self.cfg.r_comm**2:
                out.append((j, c * dx + s * dy, -s * dx + c * dy, wrap(self.heading[j] - self.heading[i])))
        return out

    def step(self, actions) -> int:
        cfg = self.cfg
        for i, (u, w) in enumerate(actions):
            u, w = clip(float(u)), clip(float(w))
            self.heading[i] = wrap(self.heading[i] + w * cfg.dtheta_max)
            self.pos[i][0] += u * cfg.v_max * cfg.dt * math.cos(self.heading[i])
            self.pos[i][1] += u * cfg.v_max * cfg.dt * math.sin(self.heading[i])
        # contacts, before the push-apart
        now = set()
        for i in range(self.n):
            for j in range(i + 1, self.n):
                dx, dy = self.pos[j][0] - self.pos[i][0], self.pos[j][1] - self.pos[i][1]
                if math.sqrt(dx * dx + dy * dy) < cfg.contact_dist:
                    now.add((i, j))
        onsets = len(now - self.in_contact)
        self.in_contact = now
        self.collisions += onsets
        # one pass in index order, each pair checked with the positions as they are at its turn
        for i in range(self.n):
            for j in range(i + 1, self.n):
                dx, dy = self.pos[j][0] - self.pos[i][0], self.pos[j][1] - self.pos[i][1]
                dist = math.sqrt(dx * dx + dy * dy)
                if dist < cfg.contact_dist:
                    ux, uy = (dx / dist, dy / dist) if dist > 0 else (1.0, 0.0)
                    half = (cfg.contact_dist - dist) / 2
                    self.pos[i][0] -= half * ux
                    self.pos[i][1] -= half * uy
                    self.pos[j][0] += half * ux
                    self.pos[j][1] += half * uy
        return onsets
