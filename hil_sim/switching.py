"""Formation switching, measured: form shape A, switch every board to shape B, count the steps.

The protocol of one ordered pair (A, B): the benchmark's episodes start as usual and run `before`
steps on A (the benchmark horizon by default); `lead_for(N)` steps before that, robot 0 gets the
command to hold B from tick `before` (World.command_shape), and the boards' own SHAPE flood
(trainer/shape_flood.py, the twin of firmware/core/shape.c) carries it through the radio, so a board
that has not heard the whole shape by then switches late; then `after` more steps (the horizon
again).  Every `every` steps after the
command each episode is scored against B, and its steps to success are the first check at which
its match distance is below 0.25 d (succ@0.25d).  The final row is the benchmark's metrics at the
end, against B; coll/N counts contacts after the command only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from swarmform.spec import protocol as P

from .benchmark import EvalSpec, Policy
from .progress import progress as progress_bar
from .scoring import SUCCESS_D, score_episode, summarize
from .templates import Template
from .world import World

LEAD = 20  # ticks between handing a one-chunk command to the entry board and the switch


def lead_for(n: int) -> int:
    """Default ticks between the command and the switch for a team of n: 20 for a shape of one
    SHAPE frame (N <= 24), 10 more per further frame, since a board relays one frame a tick (measured
    with runtime/local.py, command into board 0, the last board complete after: N = 21 2 ticks at
    loss 0 and 0.5; N = 100, 5 frames, 7 ticks at loss 0, 38 at loss 0.5)."""
    chunks = -(-n // P.SHAPE_CHUNK)
    return LEAD + 10 * (chunks - 1)


@dataclass
class SwitchResult:
    first: Template
    then: Template
    steps: np.ndarray  # (episodes,) steps from the command to succ@0.25d; -1: not within `after`
    formed_before: float  # succ@0.25d on A at the switch label (the start the switch is taken from)
    metrics: dict[str, float]  # the benchmark's metrics against B, `after` steps after the label
    late: float = 0.0  # fraction of boards that switched after the label (or never), by their flood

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
               after: int | None = None, every: int = 10, progress: bool = False,
               lead: int | None = None) -> SwitchResult:
    before = proto.horizon if before is None else before
    after = proto.horizon if after is None else after
    world = World(proto.n, proto.cfg, proto.noise, radio=proto.radio)
    lead = lead_for(proto.n) if lead is None else lead
    steps, formed, finals, collisions, late = [], [], [], [], []
    bar = progress_bar(total=proto.seeds * (before + after), desc=f"{first.label} -> {then.label}",
                       unit="step", disable=not progress)
    with torch.no_grad():
        for s in range(proto.seeds):
            world.reset(first, seed=proto.seed_base + s, episodes=proto.episodes)
            policy.reset(world)
            for k in range(before):
                if k == max(0, before - lead):
                    world.command_shape(then, at=before)
                world.step(policy.act(world))
                bar.update(1)
            if before == 0:
                world.command_shape(then, at=0)
            formed.append(_match(world.positions(), first, proto.cfg.d) < SUCCESS_D)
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
            flood = getattr(world.robot_state.get("placement"), "flood", None)
            if flood is not None:
                late.append(((flood.switched_at != before) | (flood.epoch < 1)).float().mean().item())
            finals.append(world.positions())
            collisions.append((world.collisions - at_switch).cpu().numpy())
    bar.close()
    finals = np.concatenate(finals)
    scores = [score_episode(f, then.points, proto.cfg.d) for f in finals]
    metrics = summarize(scores, np.concatenate(collisions), proto.n)
    return SwitchResult(first, then, np.concatenate(steps), float(np.concatenate(formed).mean()), metrics,
                        float(np.mean(late)) if late else 0.0)


def format_switches(n: int, results: list[SwitchResult], proto: EvalSpec, after: int) -> str:
    lines = [f"N = {n}: {proto.seeds} seed(s) x {proto.episodes} episodes; switch after the first shape's "
             f"horizon, then {after} steps",
             f"{'from':<16}{'to':<16}{'formed A':>10}{'within':>10}{'median':>10}{'max':>8}"
             f"{'succ@0.25d':>12}{'worst robot':>12}{'coll/N':>9}{'late':>7}"]
    for r in results:
        ok = r.steps[r.steps >= 0]
        worst = f"{int(ok.max()):>8}" if len(ok) else f"{'-':>8}"
        lines.append(f"{r.first.label:<16}{r.then.label:<16}{r.formed_before:>10.3f}{r.within:>10.3f}"
                     f"{r.median_steps():>10.0f}{worst}{r.metrics['succ@0.25d']:>12.3f}"
                     f"{r.metrics['worst_robot']:>12.3f}{r.metrics['coll_per_n']:>9.3f}{r.late:>7.3f}")
    lines.append("within: episodes at succ@0.25d on the new shape by the end; median / max: steps from the "
                 "switch label to it (checked every 10 steps); late: boards the flood brought the shape "
                 "to after the label")
    return "\n".join(lines)
