"""bench/firmware.py: the emulated RP2040 tick counts instructions of code that really computed it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from tools import require, required

REPO = Path(__file__).resolve().parent.parent


def _bench():
    spec = importlib.util.spec_from_file_location("bench_firmware", REPO / "bench" / "firmware.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_rp2040_int8_tick_counts_and_equals_host(n10_export):
    require("arm-none-eabi-gcc")
    require("gcc")
    for mod in ("unicorn", "elftools"):
        if importlib.util.find_spec(mod) is None:
            if required():
                pytest.fail(f"python package {mod} missing (pip install -e .[dev])", pytrace=False)
            pytest.skip(f"python package {mod} missing")
    from swarmform.toolchain.host import PolicyLib

    policy = n10_export("int8")
    r = _bench().run_tick("rp2040", policy, 8, seed=3)
    assert all(n > 0 for n in r["stages"]) and r["instructions"] == sum(r["stages"])
    assert r["flash"] > 0 and r["static_ram"] > 0

    lib = PolicyLib(policy)
    x, out = r["inputs"], r["outputs"]
    k_max, hid = lib.k_max, lib.hidden
    edge = x["bench_edge"].reshape(1, k_max, -1)
    mask = x["bench_mask"].reshape(1, k_max)
    m0 = lib.stage_a(x["bench_node"][None])
    m1 = lib.stage_b(m0, x["bench_m0_nbr"].reshape(1, k_max, hid), edge, mask)
    act, h = lib.stage_c(m1, x["bench_m1_nbr"].reshape(1, k_max, hid), edge, mask, x["bench_h"][None])
    # int8 is integer arithmetic: the board and the host agree bit for bit
    np.testing.assert_array_equal(out["m0"], m0[0])
    np.testing.assert_array_equal(out["m1"], m1[0])
    np.testing.assert_array_equal(out["h"], h[0])
    np.testing.assert_array_equal(out["action"], act[0])
    assert np.any(out["m1"] != 0) and np.any(out["action"] != 0)


def test_profile_attributes_every_instruction(n10_export):
    require("arm-none-eabi-gcc")
    for mod in ("unicorn", "elftools"):
        if importlib.util.find_spec(mod) is None:
            if required():
                pytest.fail(f"python package {mod} missing (pip install -e .[dev])", pytrace=False)
            pytest.skip(f"python package {mod} missing")
    r = _bench().run_tick("rp2040", n10_export("int8"), 8, profile=True)
    f = r["functions"]
    assert sum(f.values()) == r["instructions"] and f.get("?", 0) == 0
    # the MAC loop dominates; no 64-bit multiply is left in the int8 tick, and 64-bit shifts
    # only in the softmax's once-per-layer floor
    assert max(f, key=f.get) == "nn_dot_q"
    assert not any(n in f for n in ("__muldi3", "__aeabi_lmul"))
    shifts64 = ("__ashrdi3", "__ashldi3", "__aeabi_llsl", "__aeabi_lasr")
    assert sum(v for n, v in f.items() if n in shifts64) < 100

