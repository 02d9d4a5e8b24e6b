"""World constants and the benchmark protocol (seeds x episodes per shape, table, JSON, dump)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from swarmform.hil_sim.benchmark import (
    EvalSpec,
    ShapeResult,
    format_table,
    run_protocol,
    run_shape,
    thesis_row,
    write_dump,
    write_json,
)
from swarmform.hil_sim.scoring import METRICS, score_episode
from swarmform.hil_sim.start import sample_batch
from swarmform.hil_sim.templates import builtin
from swarmform.spec.world import DEFAULT, SensorNoise, episodes_for, horizon_for


def test_world_constants_are_benchmark_md():
    assert DEFAULT.dt == 0.1
    assert DEFAULT.v_max == 0.05
    assert DEFAULT.dtheta_max == pytest.approx(math.pi / 6)
    assert DEFAULT.contact_dist == pytest.approx(0.030)
    assert DEFAULT.step_len == pytest.approx(0.005)
    assert DEFAULT.r_comm == 0.180
    assert DEFAULT.d == 0.045
    assert DEFAULT.start_min_gap == 0.040
    assert DEFAULT.start_side(25) == pytest.approx(1.6 * 0.045 * 5)
    assert not SensorNoise().enabled
    assert SensorNoise(heading_std=0.01).enabled


def test_protocol_sizes():
    assert [horizon_for(n) for n in (10, 21, 28)] == [300, 600, 600]
    assert [episodes_for(n) for n in (10, 21, 28)] == [64, 64, 16]
    spec = EvalSpec(28)
    assert (spec.seeds, spec.episodes, spec.horizon) == (5, 16, 600)
    spec = EvalSpec(10, seeds=2, episodes=3, horizon=7)
    assert (spec.seeds, spec.episodes, spec.horizon) == (2, 3, 7)


def test_thesis_rows():
    row = thesis_row(21, "circular")
    assert list(row) == [m for m in METRICS if m != "worst_robot"]  # the thesis has no worst robot
    assert row["match_d"] == 1.628 and row["succ@0.4d"] == 0.037
    assert thesis_row(10, "hexagonal")["coll_per_n"] == 1.816
    assert thesis_row(12, "hexagonal") is None


def test_a_table_prints_the_worst_robot_beside_succ_and_a_dash_for_the_thesis():
    from swarmform.hil_sim.templates import builtin

    r = ShapeResult(builtin("triangular", 10), {**dict.fromkeys(METRICS, 0.5), "worst_robot": 0.25},
                    np.zeros((1, 10, 2)), [])
    text = format_table(10, [r], EvalSpec(10, seeds=1, episodes=1), "model")
    head = next(x for x in text.splitlines() if x.startswith("shape"))
    assert head.split()[3:6] == ["succ@0.25d", "worst", "robot"]
    model = next(x for x in text.splitlines() if x.startswith("triangular"))
    thesis = next(x for x in text.splitlines() if "thesis" in x)
    assert model.split()[2:5] == ["0.500", "0.500", "0.250"]
    assert thesis.split()[1:4] == ["0.997", "0.997", "-"]


class StandStill:
    def reset(self, world):
        self.worlds = getattr(self, "worlds", 0) + 1

    def act(self, world):
        return torch.zeros_like(world.pos)


def test_run_shape_with_a_still_policy_scores_the_starts():
    tpl = builtin("circular", 21)
    spec = EvalSpec(21, seeds=2, episodes=3, horizon=2)
    policy = StandStill()
    res = run_shape(policy, tpl, spec, progress=False)
    assert policy.worlds == 2  # reset once per seed
    starts = np.concatenate([sample_batch(21, s, 3).pos for s in range(2)])
    # starts are >= 0.040 apart, so standing still leaves them untouched
    np.testing.assert_array_equal(res.finals, starts)
    want = [score_episode(p, tpl.points).match_d for p in starts]
    np.testing.assert_allclose([s.match_d for s in res.scores], want)
    assert res.metrics["match_d"] == pytest.approx(np.mean(want))
    assert res.metrics["coll_per_n"] == 0.0
    assert res.metrics["succ@0.4d"] == 0.0  # a random start is no formation

    table = format_table(21, [res], spec, label="still")
    assert "N = 21: 2 seeds x 3 episodes, horizon 2" in table
    assert "large circular" in table
    assert "1.628" in table  # the thesis row beside it


def test_json_and_dump_outputs(tmp_path):
    tpls = [builtin("triangular", 6), builtin("rectangular", 6)]
    spec = EvalSpec(6, seeds=1, episodes=2, horizon=1)
    results = run_protocol(StandStill(), tpls, spec, progress=False)
    write_json(tmp_path / "t.json", 6, results)
    doc = json.loads((tmp_path / "t.json").read_text())
    assert [r["shape"] for r in doc["rows"]] == ["triangular", "rectangular"]
    for m in METRICS:
        assert doc["mean"][m] == pytest.approx(np.mean([r.metrics[m] for r in results]))
    write_dump(tmp_path / "d.jsonl", 6, results)
    lines = (tmp_path / "d.jsonl").read_text().splitlines()
    assert len(lines) == 2
    rec = json.loads(lines[1])
    assert rec["shape"] == "rectangular" and rec["n"] == 6
    np.testing.assert_allclose(rec["episodes"], results[1].finals, atol=5e-8)
    np.testing.assert_allclose(rec["template"], tpls[1].points, atol=5e-8)


def test_large_team_protocol_and_the_mirror_rule():
    """BENCHMARK.md's large teams: horizon 900, 2 seeds x 16 episodes; a template that is not its own
    mirror image (N = 100 triangular) is reported but left out of the mean."""
    from swarmform.hil_sim.benchmark import ShapeResult, format_table, in_mean
    from swarmform.hil_sim.scoring import is_achiral

    spec = EvalSpec(100)
    assert (spec.horizon, spec.seeds, spec.episodes) == (900, 2, 16)
    assert (EvalSpec(28).horizon, EvalSpec(28).seeds) == (600, 5)
    assert not is_achiral(builtin("triangular", 100).points)
    for shape in ("rectangular", "circular", "hexagonal"):
        assert is_achiral(builtin(shape, 100).points)
    assert is_achiral(builtin("triangular", 105).points)
    rows = [ShapeResult(builtin(s, 100), dict.fromkeys(METRICS, v), None, [])
            for s, v in (("triangular", 0.0), ("rectangular", 1.0))]
    assert in_mean(rows) == [False, True]
    table = format_table(100, rows, spec, "x")
    assert "triangular *" in table and "left out of the mean" in table
    mean = [ln for ln in table.splitlines() if ln.startswith("mean")][0]
    assert mean.split()[2] == "1.000"
