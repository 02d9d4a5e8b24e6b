"""The quantizer: round trip, multipliers, formats, overflow refusals, sizes; and the layering."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from swarmform.export import footprint
from swarmform.export.errors import ScaleOverflowError
from swarmform.export.quantize import FORMAT_KEYS, frac_for, quantize, quantize_multiplier, quantize_rows
from swarmform.trainer.actor import Actor

RANGES = dict.fromkeys(FORMAT_KEYS, 4.0)


def _actor(seed=0, hidden=32):
    torch.manual_seed(seed)
    a = Actor(hidden=hidden)
    with torch.no_grad():
        for p in a.parameters():
            p.normal_(0.0, 0.3)
    return a


def test_round_trip_is_within_half_a_step():
    rng = np.random.default_rng(0)
    w = rng.normal(0, 1, (40, 19)) * rng.uniform(1e-4, 10, (40, 1))  # rows of very different size
    w[3] = 0.0  # an all-zero row
    w[5, 7] = 50.0  # one outlier
    q, s = quantize_rows(w)
    assert q.dtype == np.int8 and np.abs(q.astype(int)).max() <= 127
    err = np.abs(w - q.astype(np.float64) * s[:, None])
    assert np.all(err <= s[:, None] / 2 * (1 + 1e-12))
    assert np.all(q[3] == 0)
    assert np.all(np.abs(q).max(axis=1)[np.arange(40) != 3] == 127)  # symmetric: the max maps to 127


def test_multiplier_carries_31_bits():
    rng = np.random.default_rng(1)
    for m in np.exp(rng.uniform(math.log(1e-9), math.log(1e3), 500)):
        mult, shift = quantize_multiplier(float(m), "t")
        assert 2**30 <= mult < 2**31 and 1 <= shift <= 62
        assert abs(mult / 2.0**shift - m) <= m * 2.0**-30
    for bad in (0.0, -1.0, float("nan"), 2.0**40, 2.0**-40):
        with pytest.raises(ScaleOverflowError):
            quantize_multiplier(bad, "layer 'x'")


def test_formats_from_ranges():
    assert frac_for(4.0, "t") == 12  # 2 x 4 = 8 fits Q12 (+-8)
    assert frac_for(0.9, "t") == 14
    assert frac_for(0.0, "t") == 24  # capped at the finest format the activations accept
    assert frac_for(30.0, "t", abits=8) == 1  # int8: 60 fits Q1 (+-64)
    with pytest.raises(ScaleOverflowError, match="activation 'enc1'.*beyond the int16"):
        frac_for(1e5, "activation 'enc1'")


def test_int8_activation_out_of_range_is_refused():
    with pytest.raises(ScaleOverflowError, match="'enc2'"):
        quantize(_actor(), "int8", {**RANGES, "enc2": 3e4})


def test_bias_that_overflows_int32_is_refused():
    a = _actor()
    with torch.no_grad():
        a.enc2.weight[7].fill_(1e-9)  # a near-dead row with a real bias: a tiny weight scale
        a.enc2.bias[7] = 2.0
    with pytest.raises(ScaleOverflowError, match="layer 'enc2' row 7: bias"):
        quantize(a, "int8", RANGES)


def test_weight_bytes_known_before_quantizing():
    for hidden in (16, 32):
        a = _actor(hidden=hidden)
        for scheme in ("f32", "w8a32", "int8"):
            qm = quantize(a, scheme, RANGES if scheme == "int8" else None)
            assert footprint.weight_bytes(hidden, scheme) == qm.weight_bytes
    # f32 holds every parameter, except that each a_edge (H) is held folded as u_a = U^T a_edge (E)
    assert footprint.weight_bytes(32, "f32") == 4 * (sum(p.numel() for n, p in _actor().named_parameters()
                                                         if n != "log_std") + 2 * (20 - 32))


def test_macs_counted_from_the_loops():
    # enc 16x32 + 32x32; two messages 32x32; two receives 32 + 20x32 + 16 x (2x32 + 2x20); GRU; head
    assert footprint.macs_per_tick(32, 16) == 512 + 1024 + 2048 + 2 * (32 + 640 + 16 * 104) + 6208 + 64
    assert footprint.macs_per_tick(32, 16) == 14_528
    assert footprint.macs_per_tick(32, 8) == 12_864


def test_budgets_refuse_a_model_too_large():
    with pytest.raises(footprint.BudgetError, match="too large for rp2040.*flash"):
        footprint.check_budget("rp2040", 256, "f32")
    footprint.check_budget("rp2040", 256, "int8")  # 0.6 MB of int8 weights fit half of 2 MB
    footprint.check_budget("esp32c3", 32, "int8")
    assert footprint.check_budget("host", 4096, "f32")["weight_bytes"] > 0  # the host has no budget


def test_nothing_in_trainer_or_hil_sim_imports_export():
    root = Path(__file__).resolve().parents[1]
    for room in ("trainer", "hil_sim"):
        for path in (root / room).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
                assert not any(n == "export" or n.startswith("export.") for n in names), path
