"""What both training stages share: mixed-shape batches, validation, the run folder's log."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from swarmform.hil_sim.benchmark import EvalSpec, format_table, run_protocol
from swarmform.hil_sim.scoring import mean_row
from swarmform.hil_sim.templates import Template

from .actor import Actor
from .policy import ActorPolicy

TRAIN_SEED_BASE = 1_000_000  # rollout k of a stage uses seed TRAIN_SEED_BASE + k
VALID_SEED_BASE = 500_000  # checkpoint selection; the benchmark itself uses seeds 0..4


def mixed_templates(templates: list[Template], episodes: int) -> list[Template]:
    """Episode e trains on shape e mod len(shapes), so every batch holds every shape."""
    return [templates[e % len(templates)] for e in range(episodes)]


def selection_score(metrics: dict[str, float]) -> float:
    """Checkpoint order: strict success first, then match distance, then collisions.

    match_d is capped at 1 d: a shape no checkpoint can form (the large circle) must not decide.
    """
    return (metrics["succ@0.25d"] - 0.1 * min(metrics["match_d"], 1.0)
            - 0.01 * metrics["coll_per_n"])


VALID_RANDOM_SHAPES = 4  # random achiral shapes validation adds when a run trains on random shapes


def validate(actor: Actor, templates: list[Template], n: int, episodes: int,
             horizon: int | None = None, robust: bool = False, safety: bool = False,
             random_shapes: float = 0.0, channel: str = "ideal") -> tuple[dict[str, float], str]:
    """Mean metrics over every shape on the validation seeds; `robust`: the mean of the clean row and
    the robustness table's combined row (radio loss + latency + sensing noise); `safety`: the
    policy's actions through the safety layer; `random_shapes` > 0: VALID_RANDOM_SHAPES random
    achiral shapes of the validation seed join the templates; `channel`: every row on that shared
    channel (spec/channel.py)."""
    from dataclasses import replace

    from swarmform.hil_sim.radio import RadioConfig
    from swarmform.hil_sim.robustness import BY_NAME
    from swarmform.hil_sim.templates import random_shapes as random_set

    from .safety import SafePolicy

    if random_shapes > 0:
        templates = [*templates, *random_set(n, VALID_RANDOM_SHAPES, VALID_SEED_BASE)]

    cases = [BY_NAME["clean"], BY_NAME["loss 0.2 + lat 1 + noise"]] if robust else [None]
    rows, tables = [], []
    actor.eval()
    for case in cases:
        radio = case and case.radio
        if channel != "ideal":
            radio = replace(radio, channel=channel) if radio else RadioConfig(channel=channel)
        spec = EvalSpec(n, seeds=1, episodes=episodes, horizon=horizon, seed_base=VALID_SEED_BASE,
                        noise=case and case.noise, radio=radio)
        policy = SafePolicy(ActorPolicy(actor)) if safety else ActorPolicy(actor)
        results = run_protocol(policy, templates, spec, progress=False)
        rows.append(mean_row([r.metrics for r in results]))
        tables.append((f"[{case.name}]\n" if case else "") + format_table(n, results, spec, "model"))
    actor.train()
    return mean_row(rows), "\n".join(tables)


def log_and_keep_best(stage: str, actor: Actor, it: int, iterations: int, eval_every: int,
                      eval_episodes: int, templates: list[Template], n: int, best: float, msg: str,
                      rec: dict, log: RunLog, wall: float, meta: dict, robust: bool = False,
                      safety: bool = False, random_shapes: float = 0.0, channel: str = "ideal") -> float:
    """The end of a training iteration, shared by BC and PPO: every `eval_every` iterations (and the
    last) validate deterministically, keep `<stage>_best.pt` when it beats `best`; log either way."""
    from .checkpoint import save_model

    if (it + 1) % eval_every == 0 or it + 1 == iterations:
        metrics, table = validate(actor, templates, n, eval_episodes, robust=robust, safety=safety,
                                  random_shapes=random_shapes, channel=channel)
        score = selection_score(metrics)
        rec.update(metrics)
        log.text(f"{msg} score {score:.4f}\n{table}")
        if score > best:
            best = score
            save_model(log.out / f"{stage}_best.pt", actor, stage=stage, iteration=it, valid=metrics,
                       train_wall_s=wall, **meta)
    else:
        log.text(msg)
    log.record(**rec)
    return best


class RunLog:
    """train.log (human) and history.jsonl (one record per evaluation, for `swarmform plot`)."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.t0 = time.time()

    def elapsed(self) -> float:
        return time.time() - self.t0

    def text(self, msg: str) -> None:
        with open(self.out / "train.log", "a") as fh:
            fh.write(f"[{time.strftime('%H:%M:%S')}] {msg}\n")

    def record(self, **fields) -> None:
        clean = {k: (float(v) if isinstance(v, (np.floating, float)) else v) for k, v in fields.items()}
        with open(self.out / "history.jsonl", "a") as fh:
            fh.write(json.dumps(clean) + "\n")
