"""The benchmark protocol: run a policy on seeds x episodes per shape, score, tabulate.

A policy is anything with reset(world) and act(world) -> (E, N, 2) actions; the protocol is the
same for the spring teacher, a trained actor and the compiled C policy.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from swarmform.spec.world import DEFAULT, SensorNoise, WorldConfig, episodes_for, horizon_for, seeds_for

from .progress import progress as progress_bar
from .radio import RadioConfig
from .scoring import METRICS, EpisodeScore, is_achiral, mean_row, score_episode, summarize
from .start import sample_batch, slots_from_latents
from .templates import Template
from .world import World

_TICK_US = DEFAULT.dt * 1e6

# Tables 4.2-4.4 of the thesis: (succ@0.4d, succ@0.25d, agent match, match_d, coll/N)
THESIS = {
    (10, "triangular"): (0.997, 0.997, 0.972, 0.092, 0.871),
    (10, "hexagonal"): (1.000, 0.997, 0.968, 0.095, 1.816),
    (10, "circular"): (0.997, 0.991, 0.990, 0.081, 0.861),
    (10, "rectangular"): (1.000, 0.963, 0.850, 0.146, 0.981),
    (21, "triangular"): (0.975, 0.822, 0.674, 0.225, 6.60),
    (21, "hexagonal"): (0.997, 0.584, 0.593, 0.235, 5.83),
    (21, "rectangular"): (0.922, 0.444, 0.533, 0.284, 8.36),
    (21, "circular"): (0.037, 0.000, 0.071, 1.628, 4.25),
    (28, "triangular"): (0.388, 0.188, 0.312, 0.573, 5.10),
    (28, "hexagonal"): (0.688, 0.225, 0.364, 0.428, 4.39),
    (28, "rectangular"): (0.500, 0.350, 0.378, 0.550, 4.58),
    (28, "circular"): (0.000, 0.000, 0.020, 3.356, 4.59),
}

EVAL_SEED_BASE = 0  # evaluation seeds are 0..seeds-1; training draws from 1_000_000 on


class Policy(Protocol):
    def reset(self, world: World) -> None: ...
    def act(self, world: World) -> torch.Tensor: ...


_THESIS_METRICS = ("succ@0.4d", "succ@0.25d", "agent_match", "match_d", "coll_per_n")  # it has no worst robot


def thesis_row(n: int, shape: str) -> dict[str, float] | None:
    ref = THESIS.get((n, shape))
    return None if ref is None else dict(zip(_THESIS_METRICS, ref, strict=True))


@dataclass
class ShapeResult:
    template: Template
    metrics: dict[str, float]
    finals: np.ndarray  # (episodes, N, 2)
    scores: list[EpisodeScore] = field(repr=False)
    #: the boards' slot handshake over the episodes (handshake_summary); None: a policy without one
    handshake: dict | None = None
    #: what the shared channel did (channel_summary); None: no shared channel
    channel: dict | None = None


@dataclass
class EvalSpec:
    n: int
    seeds: int | None = None  # BENCHMARK default by N
    episodes: int | None = None  # per seed; BENCHMARK default by N
    horizon: int | None = None  # BENCHMARK default by N
    noise: SensorNoise | None = None
    cfg: WorldConfig = DEFAULT
    seed_base: int = EVAL_SEED_BASE  # trainers validate on other seeds than the benchmark's
    radio: RadioConfig | None = None  # None: every neighbour message arrives in its own tick
    #: "free": boards on their own clocks, the policy's run_free runs each seed's episodes
    #: (trainer/free_time.py); "world": every robot acts once per world step
    clock: str = "world"

    def __post_init__(self):
        self.seeds = seeds_for(self.n) if self.seeds is None else self.seeds
        self.episodes = episodes_for(self.n) if self.episodes is None else self.episodes
        self.horizon = horizon_for(self.n) if self.horizon is None else self.horizon


def run_shape(policy: Policy, template: Template, proto: EvalSpec, progress: bool = True,
              desc: str = "") -> ShapeResult:
    world = World(proto.n, proto.cfg, proto.noise, radio=proto.radio)
    finals, collisions, handshakes, channels = [], [], [], []
    bar = progress_bar(total=proto.seeds * proto.horizon, desc=desc or template.label, unit="step",
                       disable=not progress)
    with torch.no_grad():
        for s in range(proto.seeds):
            if proto.clock == "free":  # the policy runs its boards' own clocks (Policy.run_free)
                final, coll, hs = policy.run_free(template, proto.seed_base + s, proto)
                finals.append(final)
                collisions.append(coll)
                z = sample_batch(proto.n, proto.seed_base + s, proto.episodes, proto.cfg).z
                handshakes.append((hs, z))
                bar.update(proto.horizon)
                continue
            world.reset(template, seed=proto.seed_base + s, episodes=proto.episodes)
            policy.reset(world)
            for _ in range(proto.horizon):
                world.step(policy.act(world))
                bar.update(1)
            finals.append(world.positions())
            collisions.append(world.collisions.cpu().numpy())
            handshakes.append((world.robot_state.get("handshake"), world.z.cpu().numpy()))
            if world.radio is not None:
                channels += world.radio.channel
    bar.close()
    finals = np.concatenate(finals)
    scores = [score_episode(f, template.points, proto.cfg.d) for f in finals]
    metrics = summarize(scores, np.concatenate(collisions), proto.n)
    return ShapeResult(template, metrics, finals, scores, handshake_summary(handshakes),
                       channel_summary(channels, proto.n))


def channel_summary(counts: list[dict], n: int) -> dict | None:
    """Over every episode's shared-channel counts (hil_sim/radio.shared_channel): the channel's
    utilisation (% of the ticks' time on the air), and per robot and tick the frames that collided,
    never got on the air, came in late (per receiver in range) or were dropped at a full receive
    queue (per receiver).  None without a shared channel."""
    counts = [c for c in counts if c]
    if not counts:
        return None
    ticks = sum(c["ticks"] for c in counts)
    per = lambda key: sum(c[key] for c in counts) / (ticks * n)  # noqa: E731
    return {"utilisation": 100.0 * sum(c["busy_us"] for c in counts) / (ticks * _TICK_US),
            "collided": per("collided"), "unsent": per("unsent"), "late": per("late"),
            "queue_dropped": per("queue_dropped")}


def handshake_summary(runs: list) -> dict | None:
    """Over (outcome, z) per seed (outcome: trainer/handshake.py's HandshakeOutcome, the boards'
    handshake at each episode's start; z the episodes' latents): episodes whose every claim was the
    rank of the latents, episodes with a slot claimed twice, rounds (the highest a board reached)
    mean and max.  None when the policy ran no handshake (the teacher)."""
    if not runs or any(hs is None for hs, _ in runs):
        return None
    right = sum(int(hs.right(slots_from_latents(z)).sum()) for hs, z in runs)
    twice = sum(int(hs.duplicates().sum()) for hs, _ in runs)
    rounds = np.concatenate([hs.rounds.max(-1) for hs, _ in runs])
    return {"episodes": int(len(rounds)), "right": right, "claimed_twice": twice,
            "rounds_mean": float(rounds.mean()), "rounds_max": int(rounds.max())}


def run_protocol(policy: Policy, templates: list[Template], proto: EvalSpec,
                 progress: bool = True, label: str = "") -> list[ShapeResult]:
    """Every shape in turn; `label` (e.g. "model", "teacher") prefixes each shape's progress line."""
    return [run_shape(policy, t, proto, progress, desc=f"{label} {t.label}".strip()) for t in templates]


# ---- reporting ----------------------------------------------------------------------------------
_HEAD = ("succ@0.4d", "succ@0.25d", "worst robot", "agent match", "match_d", "coll/N")


def _fmt(row: dict[str, float] | None) -> str:
    """A row's metrics in the table's columns; one it lacks or did not measure prints as -."""
    row = row or {}
    return "".join(f"{row[m]:>12.3f}" if row.get(m) is not None and row[m] == row[m] else f"{'-':>12}"
                   for m in METRICS)


def in_mean(results: list[ShapeResult]) -> list[bool]:
    """Which shapes the mean row counts: every achiral template (BENCHMARK.md); all, if none is."""
    keep = [is_achiral(r.template.points) for r in results]
    return keep if any(keep) else [True] * len(results)


def format_table(n: int, results: list[ShapeResult], proto: EvalSpec,
                 label: str = "teacher", extra: dict[str, list[dict[str, float]]] | None = None) -> str:
    """One row per shape (plus any `extra` rows, e.g. the teacher beside a model), the thesis row
    beside each, then the mean over the achiral templates (a chiral one is marked with *)."""
    radio = "" if proto.radio is None else f"; radio: {proto.radio.label()}"
    radio += "; boards on free-running clocks" if proto.clock == "free" else ""
    extra = extra or {}
    w = max(18, 2 + max(len(x) for x in (label, "thesis", *extra)))  # the policy column
    lines = [f"N = {n}: {proto.seeds} seeds x {proto.episodes} episodes, horizon {proto.horizon}{radio}",
             f"{'shape':<16}{'policy':<{w}}" + "".join(f"{h:>12}" for h in _HEAD)]
    keep = in_mean(results)
    for k, r in enumerate(results):
        lab = r.template.label + ("" if keep[k] else " *")
        lines.append(f"{lab:<16}{label:<{w}}" + _fmt(r.metrics))
        for name, rows in extra.items():
            lines.append(f"{'':<16}{name:<{w}}" + _fmt(rows[k]))
        if thesis_row(n, r.template.name) is not None:  # a shape of the thesis' tables
            lines.append(f"{'':<16}{'thesis':<{w}}" + _fmt(thesis_row(n, r.template.name)))
    counted = [r.metrics for r, k in zip(results, keep, strict=True) if k]
    lines.append(f"{'mean':<16}{label:<{w}}" + _fmt(mean_row(counted)))
    for name, rows in extra.items():
        rows_in = [x for x, k in zip(rows, keep, strict=True) if k]
        lines.append(f"{'':<16}{name:<{w}}" + _fmt(mean_row(rows_in)))
    refs = [thesis_row(n, r.template.name) for r in results]
    if all(refs):
        lines.append(f"{'':<16}{'thesis':<{w}}" + _fmt(mean_row(refs)))
    if not all(keep):
        lines.append("* not its own mirror image: reported, left out of the mean (BENCHMARK.md)")
    return "\n".join(lines)


def write_json(path: str | Path, n: int, results: list[ShapeResult]) -> None:
    def clean(m):  # a metric that was not measured (coll/N of a re-scored dump) is null, not NaN
        return {k: (None if v != v else v) for k, v in m.items()}

    keep = in_mean(results)
    pairs = list(zip(results, keep, strict=True))
    rows = [{"shape": r.template.label, **clean(r.metrics), "in_mean": k,
             **({"handshake": r.handshake} if r.handshake is not None else {}),
             **({"channel": r.channel} if r.channel is not None else {})} for r, k in pairs]
    doc = {"n": n, "rows": rows, "mean": clean(mean_row([r.metrics for r, k in pairs if k]))}
    Path(path).write_text(json.dumps(doc, indent=2) + "\n")


def write_dump(path: str | Path, n: int, results: list[ShapeResult]) -> None:
    """One JSON object per line and shape; 'template' (metres) lets anyone re-score user shapes."""
    with open(path, "w") as fh:
        for r in results:
            fh.write(json.dumps({"n": n, "shape": r.template.name,
                                 "episodes": np.round(r.finals, 7).tolist(),
                                 "template": np.round(r.template.points, 7).tolist()}) + "\n")
