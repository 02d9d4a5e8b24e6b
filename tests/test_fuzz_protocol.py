"""A short run of bench/fuzz_protocol.py: the decoder and the board state machine, built with
ASan + UBSan, take valid, mutated and random frames without a finding, and the mix really
reaches whole ticks and every kind of rejection."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _fuzz():
    spec = importlib.util.spec_from_file_location("fuzz_protocol", REPO / "bench" / "fuzz_protocol.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.toolchain
@pytest.mark.parametrize("scheme", ["f32", "int8"])
def test_short_sanitized_fuzz_run(n10_export, scheme):
    from tools import require

    require("gcc")
    out = _fuzz().run(n10_export(scheme), inputs=30_000, seed=1)
    assert out["inputs"] == 30_000 and out["frames"] > 20_000
    assert out["errors"] > 1_000 and out["ticks"] > 10  # rejections and whole ticks both happen
    assert all(n > 0 for n in out["phases"][1:])  # every waiting phase was visited, the handshake too
    assert out["handshake_polls"] > 100  # ... and it ran there (its sends, its chunks taken)
