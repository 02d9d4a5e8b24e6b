"""Simulator throughput: robot-steps per second with the spring teacher acting (and the placement teacher).

For each (N, E) the batched torch world (with its compiled kernels, hil_sim/native, where a C
compiler is at hand) is timed over --steps steps after a warm-up, beside two baselines on the same
starts: a plain numpy step of the same world and teacher written here (`NumpyWorld`, vectorised over
episodes the obvious way, its push-apart a Python loop over the pairs that can touch), and the plain
per-robot Python reference the tests hold the world to (hil_sim.reference, a few episodes).  The
ratios are the batched world's over each baseline, measured in the same run; CPU seconds are printed
beside wall seconds (the machine is shared).

    python bench/world.py [--steps 50] [--threads T]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from swarmform.hil_sim import World
from swarmform.hil_sim.reference import ReferenceWorld
from swarmform.hil_sim.start import sample_batch
from swarmform.hil_sim.templates import builtin
from swarmform.spec.world import DEFAULT
from swarmform.trainer.teacher import SpringTeacher, placement_action, spring_action_one

CASES = [(10, 64), (10, 1024), (28, 16), (28, 256), (100, 16), (105, 16)]
PLACEMENT_CASES = [(10, 64), (28, 16), (100, 16), (105, 16)]  # the placement teacher acting


class NumpyWorld:
    """BENCHMARK.md's world and the thesis' spring teacher in plain numpy, E episodes at once."""

    def __init__(self, pos: np.ndarray, heading: np.ndarray, d_pair: np.ndarray, cfg=DEFAULT):
        self.pos, self.heading, self.d_pair, self.cfg = pos.copy(), heading.copy(), d_pair, cfg
        n = pos.shape[1]
        self.pi, self.pj = np.triu_indices(n, 1)
        self.contact = np.zeros((pos.shape[0], len(self.pi)), dtype=bool)
        self.collisions = np.zeros(pos.shape[0], dtype=np.int64)

    def teacher(self) -> np.ndarray:
        cfg = self.cfg
        diff = self.pos[:, None, :, :] - self.pos[:, :, None, :]  # [e, i, j] = p_j - p_i
        c, s = np.cos(self.heading)[..., None], np.sin(self.heading)[..., None]
        bx = c * diff[..., 0] + s * diff[..., 1]
        by = -s * diff[..., 0] + c * diff[..., 1]
        r = np.sqrt(bx**2 + by**2)
        m = (r < cfg.r_comm) & ~np.eye(self.pos.shape[1], dtype=bool)
        safe = np.where(m, r, 1.0)
        err = np.where(m, r - self.d_pair, 0.0)
        fx, fy = (err * bx / safe).sum(-1), (err * by / safe).sum(-1)
        angle = np.arctan2(fy, fx)
        w = np.clip(angle / cfg.dtheta_max, -1, 1)
        u = np.clip(np.hypot(fx, fy) / (0.05 * cfg.d), 0, 1) * np.clip(np.cos(angle), 0, None)
        return np.stack([u, w], -1)

    def step(self, action: np.ndarray) -> None:
        cfg = self.cfg
        a = np.clip(action, -1, 1)
        h = np.pi - np.mod(np.pi - (self.heading + a[..., 1] * cfg.dtheta_max), 2 * np.pi)
        self.heading = np.where(h <= -np.pi, h + 2 * np.pi, h)
        step = a[..., 0] * cfg.v_max * cfg.dt
        pos = self.pos + step[..., None] * np.stack([np.cos(self.heading), np.sin(self.heading)], -1)
        gap = np.linalg.norm(pos[:, self.pj] - pos[:, self.pi], axis=-1)
        touching = gap < cfg.contact_dist
        self.collisions += (touching & ~self.contact).sum(1)
        self.contact = touching
        self.pos = self._push_apart(pos, gap)

    def _push_apart(self, pos: np.ndarray, gap: np.ndarray) -> np.ndarray:
        """The sequential i < j pass over the pairs that can touch during it, episodes in parallel;
        where a skipped pair could have been reached (its gap not above both robots' total push),
        the episode is done again over every pair."""
        dc = self.cfg.contact_dist
        cand = gap < dc + 0.004
        out, moved = self._pass(pos, np.nonzero(cand.any(0))[0], cand)
        reach = moved[:, self.pi] + moved[:, self.pj]
        redo = (~cand & (gap - reach < dc)).any(1)
        if redo.any():
            full = np.ones_like(cand[redo])
            out[redo] = self._pass(pos[redo], np.arange(len(self.pi)), full)[0]
        return out

    def _pass(self, pos, pairs, cand):
        out, dc = pos.copy(), self.cfg.contact_dist
        moved = np.zeros(pos.shape[:2])
        for k in pairs:
            i, j = self.pi[k], self.pj[k]
            d = out[:, j] - out[:, i]
            dist = np.sqrt((d**2).sum(-1))
            push = cand[:, k] & (dist < dc)
            if not push.any():
                continue
            unit = np.where((dist > 0)[:, None], d / np.where(dist > 0, dist, 1.0)[:, None], [1.0, 0.0])
            half = np.where(push, (dc - dist) / 2, 0.0)
            out[:, i] -= half[:, None] * unit
            out[:, j] += half[:, None] * unit
            moved[:, i] += half
            moved[:, j] += half
        return out, moved


def timed(fn) -> tuple[float, float]:
    """(wall, CPU) seconds of fn()."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def numpy_rate(n: int, e: int, steps: int) -> tuple[float, float]:
    tpl = builtin("hexagonal", n)
    start = sample_batch(n, 0, e)
    d = tpl.distances
    d_pair = np.stack([d[np.ix_(s, s)] for s in start.slot])
    world = NumpyWorld(start.pos, start.heading, d_pair)
    for _ in range(5):
        world.step(world.teacher())

    def run():
        for _ in range(steps):
            world.step(world.teacher())

    wall, cpu = timed(run)
    return n * e * steps / wall, n * e * steps / cpu


def batched_rate(n: int, e: int, steps: int) -> tuple[float, float]:
    world = World(n)
    world.reset(builtin("hexagonal", n), seed=0, episodes=e)
    teacher = SpringTeacher()
    for _ in range(5):  # warm-up, and leave the tightly packed start behind
        world.step(teacher.act(world))

    def run():
        with torch.no_grad():
            for _ in range(steps):
                world.step(teacher.act(world))

    wall, cpu = timed(run)
    return n * e * steps / wall, n * e * steps / cpu


def placement_rate(n: int, e: int, steps: int) -> tuple[float, float]:
    """Robot-steps/s of the world with the placement teacher acting, and the share of the time spent in
    the boards' placement and handshake (trainer.placement.SwarmPlacement.tick)."""
    from swarmform.trainer.placement import targets

    world = World(n)
    world.reset(builtin("hexagonal", n), seed=0, episodes=e)
    for _ in range(5):
        world.step(placement_action(targets(world), world.sense(), world.cfg))
    in_placement = 0.0
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            f0 = time.perf_counter()
            target = targets(world)
            in_placement += time.perf_counter() - f0
            world.step(placement_action(target, world.sense(), world.cfg))
    wall = time.perf_counter() - t0
    return n * e * steps / wall, in_placement / wall


def reference_rate(n: int, steps: int, episodes: int = 2) -> float:
    tpl = builtin("hexagonal", n)
    dist = tpl.distances
    start = sample_batch(n, 0, episodes)
    t0 = time.perf_counter()
    for e in range(episodes):
        ref = ReferenceWorld(start.pos[e], start.heading[e])
        slot = start.slot[e]
        for _ in range(steps):
            acts = [spring_action_one([(x, y, dist[slot[i], slot[j]]) for j, x, y, _ in ref.neighbours(i)])
                    for i in range(n)]
            ref.step(acts)
    return n * episodes * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    from swarmform.hil_sim.native import load

    kernels = "compiled kernels" if load() is not None else "torch only (no C compiler)"
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, float64, teacher acting, {kernels}")
    print("robot-steps/s by wall time (by CPU time in brackets); ratios by wall time")
    print(f"{'N':>5}{'E':>7}{'batched':>24}{'numpy step':>24}{'vs numpy':>10}{'per-robot ref':>15}"
          f"{'vs ref':>8}")
    for n, e in CASES:
        fast, fast_cpu = batched_rate(n, e, args.steps)
        np_wall, np_cpu = numpy_rate(n, e, args.steps)
        slow = reference_rate(n, max(3, args.steps // 10))
        print(f"{n:>5}{e:>7}{fast:>13,.0f} ({fast_cpu:>8,.0f}){np_wall:>13,.0f} ({np_cpu:>8,.0f})"
              f"{fast / np_wall:>9.2f}x{slow:>15,.0f}{fast / slow:>7.0f}x", flush=True)
    print("\nthe placement teacher acting (the boards' placement consensus and slot handshake, then drive)")
    print(f"{'N':>5}{'E':>7}{'batched robot-steps/s':>24}{'share in placement':>22}")
    for n, e in PLACEMENT_CASES:
        rate, share = placement_rate(n, e, args.steps)
        print(f"{n:>5}{e:>7}{rate:>24,.0f}{share:>21.0%}", flush=True)


if __name__ == "__main__":
    main()
