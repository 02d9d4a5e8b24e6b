"""Formation switching, measured: form shape A, switch every board to shape B, count the steps.

The protocol of one ordered pair (A, B): the benchmark's episodes start as usual and run `before`
steps on A (the benchmark horizon by default); at that tick every board switches to B (on a real
swarm the SHAPE flood, firmware/core/shape.c, brings the command by a stated tick; the runtime
measures that part); then `after` more steps (the horizon again).  Every `every` steps after the
command each episode is scored against B, and its steps to success are the first check at which
its match distance is below 0.25 d (succ@0.25d).  The final row is the benchmark's metrics at the
end, against B; coll/N counts contacts after the command only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .benchmark import EvalSpec, Policy
from .progress import progress as progress_bar
from .scoring import SUCCESS_D, score_episode, summarize
from .templates import Template
from .world import World


@dataclass
class SwitchResult:
    first: Template
    then: Template
    steps: np.ndarray  # (episodes,) steps from the command to succ@0.25d; -1: not within `after`
    formed_before: float  # succ@0.25d on A at the command (the start the switch is taken from)
    metrics: dict[str, float]  # the benchmark's metrics against B, `after` steps after the command

    @property
    def within(self) -> float:
        """Fraction of episodes that reached succ@0.25d on B within the steps run after the command."""
        return float((self.steps >= 0).mean())

    def median_steps(self) -> float:
        ok = self.steps[self.steps >= 0]
        return float(np.median(ok)) if len(ok) else float("nan")


def _match(final: np.ndarray, template: Template, d: float) -> np.ndarray:
    return np.array([score_episode(f, template.points, d).match_d for f in final])


def run_switch(policy: Policy, first: Template, then: Template, proto: EvalSpec, before: int | None = None,
               after: int | None = None, every: int = 10, progress: bool = False) -> SwitchResult:
    before = proto.horizon if before is None else before
    after = proto.horizon if after is None else after
    world = World(proto.n, proto.cfg, proto.noise, radio=proto.radio)
    steps, formed, finals, collisions = [], [], [], []
    bar = progress_bar(total=proto.seeds * (before + after), desc=f"{first.label} -> {then.label}",
                       unit="step", disable=not progress)
    with torch.no_grad():
        for s in range(proto.seeds):
            world.reset(first, seed=proto.seed_base + s, episodes=proto.episodes)
            policy.reset(world)
            for _ in range(before):
                world.step(policy.act(world))
                bar.update(1)
            formed.append(_match(world.positions(), first, proto.cfg.d) < SUCCESS_D)
            world.switch_shape(then)
            at_switch = world.collisions.clone()
            reached = np.full(proto.episodes, -1)
            for k in range(1, after + 1):
                world.step(policy.act(world))
                bar.update(1)
                if k % every == 0 or k == after:
                    todo = np.where(reached < 0)[0]
                    if len(todo):
                        md = _match(world.positions()[todo], then, proto.cfg.d)
                        reached[todo[md < SUCCESS_D]] = k
            steps.append(reached)
            finals.append(world.positions())
            collisions.append((world.collisions - at_switch).cpu().numpy())
    bar.close()
    finals = np.concatenate(finals)
    scores = [score_episode(f, then.points, proto.cfg.d) for f in finals]
    metrics = summarize(scores, np.concatenate(collisions), proto.n)
    return SwitchResult(first, then, np.concatenate(steps), float(np.concatenate(formed).mean()), metrics)


def format_switches(n: int, results: list[SwitchResult], proto: EvalSpec, after: int) -> str:
    lines = [f"N = {n}: {proto.seeds} seed(s) x {proto.episodes} episodes; switch after the first shape's "
             f"horizon, then {after} steps",
             f"{'from':<16}{'to':<16}{'formed A':>10}{'within':>10}{'median':>10}{'max':>8}"
             f"{'succ@0.25d':>12}{'worst robot':>12}{'coll/N':>9}"]
    for r in results:
        ok = r.steps[r.steps >= 0]
        worst = f"{int(ok.max()):>8}" if len(ok) else f"{'-':>8}"
        lines.append(f"{r.first.label:<16}{r.then.label:<16}{r.formed_before:>10.3f}{r.within:>10.3f}"
                     f"{r.median_steps():>10.0f}{worst}{r.metrics['succ@0.25d']:>12.3f}"
                     f"{r.metrics['worst_robot']:>12.3f}{r.metrics['coll_per_n']:>9.3f}")
    lines.append("within: episodes at succ@0.25d on the new shape by the end; median / max: steps from the "
                 "command to it (checked every 10 steps)")
    return "\n".join(lines)
