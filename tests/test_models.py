"""The shipped models: they load, they are what their cards say, and they still form shapes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from swarmform.hil_sim.benchmark import EvalSpec, run_protocol
from swarmform.hil_sim.templates import resolve
from swarmform.trainer.checkpoint import load_model
from swarmform.trainer.policy import ActorPolicy

MODELS = sorted((Path(__file__).resolve().parents[1] / "models").glob("n*.pt"))


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_models_are_shipped():
    assert {p.stem for p in MODELS} >= {"n10", "n21", "n28"}


@pytest.mark.parametrize("path", MODELS, ids=lambda p: p.stem)
def test_model_loads_and_matches_its_card(path):
    assert path.stat().st_size < 5 * 2**20
    actor, meta = load_model(path)
    assert f"n{meta['n_train']}" == path.stem
    assert set(meta["shapes"]) == {"triangular", "hexagonal", "circular", "rectangular"}
    card = path.with_suffix(".md").read_text()
    assert meta["hash"] in card
    assert re.search(r"succ@0\.25d", card)


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in MODELS if p.stem == "n10"], ids=lambda p: p.stem)
def test_n10_model_still_forms_every_shape(path):
    """A small, seeded slice of the benchmark: the shipped N = 10 model must still succeed."""
    actor, _ = load_model(path)
    spec = EvalSpec(10, seeds=1, episodes=4)
    results = run_protocol(ActorPolicy(actor), resolve("all", 10), spec, progress=False)
    for r in results:
        assert r.metrics["succ@0.25d"] >= 0.75, (r.template.name, r.metrics)


@pytest.mark.slow
def test_one_model_file_serves_every_team_size():
    """Contract v3 sizes nothing by the team: the shipped N = 10 file runs at N = 10, 21, 28 and 100
    (the wire's limit is TEAM_MAX, 254) and brings every team nearer its shape than it started."""
    from swarmform.hil_sim.benchmark import run_shape
    from swarmform.hil_sim.templates import builtin

    actor, meta = load_model(Path(__file__).resolve().parents[1] / "models" / "n10.pt")
    from swarmform.spec.limits import TEAM_MAX

    assert meta["n_max"] == TEAM_MAX
    for n in (10, 21, 28, 100):
        shape = builtin("rectangular", n)
        start, end = (run_shape(ActorPolicy(actor), shape, EvalSpec(n, seeds=1, episodes=2, horizon=h),
                                progress=False).metrics["match_d"] for h in (0, 150))
        assert end < 0.5 * start, (n, start, end)


def test_a_fine_tunes_card_says_what_it_started_from_and_added():
    """trainer/commands.py's card lines for a fine-tune: the base model's hash and command (kept in
    the file: the init path may hold another model by now), what its episodes added, and a
    quant-aware pass after it."""
    from swarmform.trainer.commands import _lineage_lines

    meta = {"init": "models/n10.pt", "switch": True, "random_shapes": 0.5, "safety": True, "radio": "off",
            "init_from": {"hash": "ab" * 32, "command": "swarmform train --n 10", "train_wall_s": 240.0,
                          "quant_aware": {"command": "swarmform quant-aware --model p.pt"}},
            "quant_aware": {"command": "swarmform quant-aware --model m.pt --out q", "train_wall_s": 120.0}}
    first, qat = _lineage_lines(meta)
    assert "ab" * 32 in first and "`swarmform train --n 10` in 4.0 min, then `swarmform quant-aware" in first
    assert "formation switch" in first and "0.5 of the episodes on random achiral shapes" in first
    assert "safety layer" in first and "radios" not in first
    assert qat == "- then onto the int8 weight grid: `swarmform quant-aware --model m.pt --out q` (2.0 min)"
    assert _lineage_lines({"init": None, "radio": "off"}) == []  # trained from scratch: nothing to say


def test_the_shipped_n10_is_trained_for_switching_and_on_the_int8_grid():
    _, meta = load_model(MODELS[0].with_name("n10.pt"))
    assert meta["switch"] is True and meta["random_shapes"] > 0 and meta["init_from"]["hash"]
    assert meta["quant_aware"]["from"] != meta["init_from"]["hash"]  # the grid pass came after the fine-tune
    assert "formation switch" in MODELS[0].with_name("n10.md").read_text()
