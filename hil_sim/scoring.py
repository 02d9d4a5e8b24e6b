"""The scorer of BENCHMARK.md: best of 360 one-degree rotations, Hungarian matching, no reflection."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from swarmform.spec.world import DEFAULT

ROTATIONS = np.deg2rad(np.arange(360))
_ROT = np.stack([np.stack([np.cos(ROTATIONS), -np.sin(ROTATIONS)], -1),
                 np.stack([np.sin(ROTATIONS), np.cos(ROTATIONS)], -1)], -2)  # (360, 2, 2)

METRICS = ("succ@0.4d", "succ@0.25d", "worst_robot", "agent_match", "match_d", "coll_per_n")
SUCCESS_D = 0.25  # the strict success: match_d below it (succ@0.25d), every robot below it (worst robot)


@dataclass(frozen=True)
class EpisodeScore:
    match_d: float  # mean matched distance / d at the best rotation
    agent_match: float  # fraction of robots matched closer than 0.25 d
    worst_d: float  # largest matched distance / d at the best rotation (the robot farthest off)
    rotation_deg: int  # best rotation of the template
    assignment: np.ndarray  # (N,) template point matched to each robot
    aligned: np.ndarray  # (N, 2) template points rotated and moved onto the robots' centroid


def score_episode(final: np.ndarray, template: np.ndarray, d: float = DEFAULT.d) -> EpisodeScore:
    p = np.asarray(final, dtype=np.float64)
    q = np.asarray(template, dtype=np.float64)
    if p.shape != q.shape:
        raise ValueError(f"{len(p)} robots against a template of {len(q)} points")
    centroid = p.mean(0)
    p = p - centroid
    q = q - q.mean(0)
    rq = np.einsum("kab,nb->kna", _ROT, q)  # (360, N, 2)
    cost = np.sqrt(((p[None, :, None, :] - rq[:, None, :, :]) ** 2).sum(-1))  # (360, N robots, N points)
    best = (np.inf, 0, None)
    for k in range(len(ROTATIONS)):
        rows, cols = linear_sum_assignment(cost[k])
        mean = cost[k, rows, cols].mean()
        if mean < best[0]:
            best = (mean, k, cols)
    mean, k, cols = best
    matched = cost[k, np.arange(len(p)), cols]
    return EpisodeScore(float(mean / d), float((matched < SUCCESS_D * d).mean()), float(matched.max() / d),
                        int(k), cols, rq[k] + centroid)


def is_achiral(template: np.ndarray, d: float = DEFAULT.d) -> bool:
    """Whether the points are their own mirror image up to a rotation (to the scorer's 1 degree).

    Distances alone cannot tell a shape from its mirror image and the scorer allows no reflection,
    so BENCHMARK.md reports a chiral template but leaves it out of the mean."""
    q = np.asarray(template, dtype=np.float64)
    return score_episode(q * np.array([1.0, -1.0]), q, d).match_d < 0.01


def summarize(scores: list[EpisodeScore], collisions: np.ndarray, n: int) -> dict[str, float]:
    """Benchmark metrics over episodes; collisions are contact onsets per episode."""
    md = np.array([s.match_d for s in scores])
    return {
        "succ@0.4d": float((md < 0.4).mean()),
        "succ@0.25d": float((md < SUCCESS_D).mean()),
        # every robot in place, not only on average: the mean hides one robot far off
        "worst_robot": float(np.mean([s.worst_d < SUCCESS_D for s in scores])),
        "agent_match": float(np.mean([s.agent_match for s in scores])),
        "match_d": float(md.mean()),
        "coll_per_n": float(np.asarray(collisions, dtype=np.float64).mean() / n),
    }


def mean_row(rows: list[dict[str, float]]) -> dict[str, float]:
    """Per-metric means; a metric a row lacks (the thesis reports no worst robot) is NaN."""
    return {m: float(np.mean([r.get(m, np.nan) for r in rows])) for m in METRICS}
