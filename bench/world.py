"""Simulator throughput: robot-steps per second with the spring teacher acting (and the frame teacher).

For each (N, E) the batched torch world is timed over --steps steps after a warm-up, and the
plain per-robot Python reference (hil_sim.reference, the one the tests hold the batched world to)
is timed on a few episodes of the same starts; the last column is the speed-up.

    python bench/world.py [--steps 50] [--threads T]
"""

from __future__ import annotations

import argparse
import time

import torch

from swarmform.hil_sim import World
from swarmform.hil_sim.reference import ReferenceWorld
from swarmform.hil_sim.start import sample_batch
from swarmform.hil_sim.templates import builtin
from swarmform.trainer.teacher import SpringTeacher, frame_action, spring_action_one

CASES = [(10, 64), (10, 1024), (28, 16), (28, 256), (100, 16), (105, 16)]
FRAME_CASES = [(10, 64), (28, 16), (100, 16), (105, 16)]  # the frame teacher (trainer/frame.py) acting


def batched_rate(n: int, e: int, steps: int) -> float:
    world = World(n)
    world.reset(builtin("hexagonal", n), seed=0, episodes=e)
    teacher = SpringTeacher()
    for _ in range(5):  # warm-up, and leave the tightly packed start behind
        world.step(teacher.act(world))
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            world.step(teacher.act(world))
    return n * e * steps / (time.perf_counter() - t0)


def frame_rate(n: int, e: int, steps: int) -> tuple[float, float]:
    """Robot-steps/s of the world with the frame teacher acting, and the share of the time spent in
    the boards' frame and handshake (trainer.frame.SwarmFrame.tick)."""
    world = World(n)
    world.reset(builtin("hexagonal", n), seed=0, episodes=e)
    teacher = SpringTeacher("frame")
    teacher.reset(world)
    for _ in range(5):
        world.step(teacher.act(world))
    in_frame = 0.0
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            f0 = time.perf_counter()
            target = teacher.frame.tick(world)
            in_frame += time.perf_counter() - f0
            world.step(frame_action(target, world.sense(), world.cfg))
    wall = time.perf_counter() - t0
    return n * e * steps / wall, in_frame / wall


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
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, float64, teacher acting")
    print(f"{'N':>5}{'E':>7}{'batched robot-steps/s':>24}{'reference robot-steps/s':>26}{'speed-up':>10}")
    for n, e in CASES:
        fast = batched_rate(n, e, args.steps)
        slow = reference_rate(n, max(3, args.steps // 10))
        print(f"{n:>5}{e:>7}{fast:>24,.0f}{slow:>26,.0f}{fast / slow:>9.0f}x", flush=True)
    print("\nthe frame teacher acting (the boards' frame consensus and slot handshake, then drive)")
    print(f"{'N':>5}{'E':>7}{'batched robot-steps/s':>24}{'share in the frame':>22}")
    for n, e in FRAME_CASES:
        rate, share = frame_rate(n, e, args.steps)
        print(f"{n:>5}{e:>7}{rate:>24,.0f}{share:>21.0%}", flush=True)


if __name__ == "__main__":
    main()
