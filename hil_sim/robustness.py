"""The robustness table: the BENCHMARK protocol under radio and sensing faults, one row per case.

Every case is the full protocol (every shape, the same seeds as the clean row) in the batched world
with hil_sim.radio's model of the runtime's radio; only what goes wrong changes from row to row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarmform.spec.world import SensorNoise

from .radio import RadioConfig

NOISE = SensorNoise(range_std=0.002, bearing_std=math.radians(2), heading_std=math.radians(2))


@dataclass(frozen=True)
class Case:
    name: str
    radio: RadioConfig
    noise: SensorNoise | None = None


CASES: tuple[Case, ...] = (
    Case("clean", RadioConfig()),
    Case("loss 0.2", RadioConfig(loss=0.2)),
    Case("latency 1", RadioConfig(latency=1)),
    Case("latency 2", RadioConfig(latency=2)),
    Case("jitter 0-2", RadioConfig(jitter=2)),
    Case("loss 0.2 + lat 1 + noise", RadioConfig(loss=0.2, latency=1), NOISE),
    Case("free clocks", RadioConfig(phase=True)),
    Case("free clocks + loss 0.2", RadioConfig(loss=0.2, phase=True)),
)
BY_NAME = {c.name: c for c in CASES}

_COLS = (("succ@0.25d", "succ@0.25d"), ("worst_robot", "worst robot"), ("match_d", "match_d"),
         ("coll_per_n", "coll/N"))


def format_rows(rows: dict[str, dict[str, dict[str, float]]], n: int, note: str) -> str:
    """rows[case][policy] = mean metrics -> a text table, policies side by side."""
    policies = list(next(iter(rows.values())))
    w = max(12, *(len(p) + 2 for p in policies))
    head = f"{'case':<26}" + "".join(f"{p:>{w}}" for p in policies for _ in _COLS)
    sub = f"{'':<26}" + "".join(f"{c:>{w}}" for _ in policies for _, c in _COLS)
    lines = [f"N = {n}: {note}", head, sub]
    clean = rows.get("clean")
    for name, per in rows.items():
        cells = "".join(f"{per[p][k]:>{w}.3f}" if per[p].get(k) is not None else f"{'-':>{w}}"
                        for p in policies for k, _ in _COLS)
        lines.append(f"{name:<26}{cells}")
    if clean is not None:
        for p in policies:
            gap = max(clean[p]["succ@0.25d"] - per_p["succ@0.25d"]
                      for per in rows.values() for q, per_p in per.items() if q == p)
            lines.append(f"{p}: largest succ@0.25d drop below the clean row {gap:.3f}")
    return "\n".join(lines)
