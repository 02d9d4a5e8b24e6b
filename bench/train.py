"""Training throughput: collection and update robot-steps per second, BC and PPO, N = 10 and 28.

    python bench/train.py [--threads T]

Collection = a rollout of the actor in the world with the teacher labelling (BC) or the critic,
BC anchor and reward (PPO); update = one pass of chunked BPTT over that rollout.
"""

from __future__ import annotations

import argparse
import time

import torch

from swarmform.hil_sim.templates import resolve
from swarmform.hil_sim.world import World
from swarmform.trainer.actor import Actor
from swarmform.trainer.critic import Critic
from swarmform.trainer.dagger import BCConfig, collect, train_epoch
from swarmform.trainer.mappo import PPOConfig, rollout, update

CASES = [(10, 64, 100), (28, 16, 100)]  # N, envs, rollout steps


def row(stage: str, n: int, e: int, steps: int, collect_rate: float, update_rate: float) -> None:
    print(f"{stage:<6}{n:>4}{e:>5}{steps:>7}{collect_rate:>12,.0f}{update_rate:>12,.0f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; robot-steps per second")
    # warm-up: the first autograd pass of a process pays one-off costs that are not throughput
    warm = BCConfig(envs=4, horizon=20, chunk=10, batch_episodes=4)
    w_actor = Actor()
    w_roll = collect(w_actor, World(10), resolve("all", 10), warm, 0, 0.5)
    train_epoch(w_actor, torch.optim.Adam(w_actor.parameters()), [w_roll], warm, torch.Generator())
    print(f"{'stage':<6}{'N':>4}{'E':>5}{'steps':>7}{'collect':>12}{'update':>12}")
    for n, e, steps in CASES:
        templates = resolve("all", n)
        world = World(n)
        actor = Actor()
        gen = torch.Generator().manual_seed(0)
        robot_steps = n * e * steps

        cfg = BCConfig(envs=e, horizon=steps)
        t0 = time.perf_counter()
        roll = collect(actor, world, templates, cfg, 0, 0.5)
        t1 = time.perf_counter()
        train_epoch(actor, torch.optim.Adam(actor.parameters(), 1e-3), [roll], cfg, gen)
        t2 = time.perf_counter()
        row("bc", n, e, steps, robot_steps / (t1 - t0), robot_steps / (t2 - t1))

        pcfg = PPOConfig(envs=e, horizon=steps, epochs=1)
        critic, bc = Critic(), Actor()
        t0 = time.perf_counter()
        roll = rollout(actor, bc, critic, world, templates, pcfg, 0)
        t1 = time.perf_counter()
        update(actor, critic, torch.optim.Adam(actor.parameters(), 1e-4),
               torch.optim.Adam(critic.parameters(), 1e-3), roll, pcfg, gen, train_actor=True)
        t2 = time.perf_counter()
        row("ppo", n, e, steps, robot_steps / (t1 - t0), robot_steps / (t2 - t1))


if __name__ == "__main__":
    main()
