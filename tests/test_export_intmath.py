"""Integer activations (firmware/core/nn/act_int8.c, export/reference.py) against float math over
their full int16 input range, and the C against the Python reference bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from swarmform.export import nn_header
from swarmform.export import reference as R
from swarmform.firmware import ROOT as FIRMWARE
from swarmform.trainer.actor import ATTENTION_SLOPE

LSB = 2.0**-15
X16 = np.arange(-32767, 32768, dtype=np.int64)  # every stored int16 activation
FRACS = (8, 10, 12, 13, 15)

# The maximum errors export/README.md states, in Q15 steps (measured: 1.26, 0.99, 1.47).
EXP_MAX, SIGMOID_MAX, TANH_MAX = 1.3, 1.0, 1.5


def _elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0)))


@pytest.mark.parametrize("frac", FRACS)
def test_integer_activations_match_float_over_the_whole_int16_range(frac):
    xr = X16 / 2.0**frac
    neg = np.minimum(X16, 0)
    exp_err = np.abs(R.exp_q15(neg, frac) * LSB - np.exp(neg / 2.0**frac)).max()
    sig_err = np.abs(R.sigmoid_q15(X16, frac) * LSB - 1 / (1 + np.exp(-xr))).max()
    tanh_err = np.abs(R.tanh_q15(X16, frac) * LSB - np.tanh(xr)).max()
    elu_err = np.abs(R.elu_q(X16, frac) / 2.0**frac - _elu(xr)).max()
    assert exp_err <= EXP_MAX * LSB, exp_err / LSB
    assert sig_err <= SIGMOID_MAX * LSB, sig_err / LSB
    assert tanh_err <= TANH_MAX * LSB, tanh_err / LSB
    # elu: exp's error plus rounding into the output format
    assert elu_err <= EXP_MAX * LSB + 0.5 * 2.0**-frac, elu_err


def test_integer_activations_far_outside_int16_saturate_correctly():
    big = np.array([-(2**31 - 1), -(2**28), -(40 << 12), 40 << 12, 2**28, 2**31 - 1], dtype=np.int64)
    assert list(R.exp_q15(np.minimum(big, 0), 12)) == [0, 0, 0, 32768, 32768, 32768]
    assert list(R.sigmoid_q15(big, 12)) == [0, 0, 0, 32768, 32768, 32768]
    assert list(R.tanh_q15(big, 12)) == [-32768, -32768, -32768, 32768, 32768, 32768]
    assert R.elu_q(np.array([-(2**31 - 1)]), 12)[0] == -(1 << 12)  # elu -> -1


def test_exp_is_monotone_and_exact_at_zero():
    e = R.exp_q15(-np.arange(0, 1 << 16, dtype=np.int64), 12)
    assert e[0] == 32768
    assert np.all(np.diff(e) <= 0)


def test_the_kernels_slope_is_the_actors(monkeypatch):
    """One definition: the C macros are the actor's slope, and the Q15 one is the value the int8
    reference has always used (bit-exact C); a changed slope makes the committed header stale."""
    text = nn_header.header()
    assert f"#define NN_LEAKY_SLOPE_F32 {ATTENTION_SLOPE}f\n" in text
    assert "#define NN_LEAKY_SLOPE_Q15 6554\n" in text and R.LRELU_SLOPE_Q15 == 6554
    monkeypatch.setattr(nn_header, "ATTENTION_SLOPE", 0.1)
    assert nn_header.header() != (FIRMWARE / nn_header.OUT).read_text()


def test_leaky_relu_slope():
    x = np.array([-32767, -1000, -5, 0, 7, 32767], dtype=np.int64)
    got = R.leaky_relu_q(x)
    # rounding, plus the slope's own rounding: 6554 / 2^15 = 0.2 + 1.2e-5
    assert np.all(np.abs(got - np.where(x >= 0, x, ATTENTION_SLOPE * x)) <= 0.5 + 1.3e-5 * np.abs(x))


def test_integer_softmax_matches_float():
    rng = np.random.default_rng(0)
    for frac in (9, 11, 13):
        s = rng.integers(-8 << frac, 8 << frac, size=(4000, 16))
        mask = rng.random((4000, 16)) < 0.6
        mask[0] = False  # a robot alone
        mask[1] = [True] + [False] * 15
        got = R.softmax_masked_q15(s, mask, frac) * LSB
        ref = R.softmax_masked_f(s / 2.0**frac, mask)
        assert np.abs(got - ref).max() <= 4 * LSB
        assert np.all(got[0] == 0) and got[1, 0] == 1.0
        assert np.all(got[~mask] == 0)


# ---- the C, bit for bit ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def nn():
    from tools import require

    require("gcc")
    from nn_ops import NNLib

    return NNLib()


@pytest.mark.toolchain
@pytest.mark.parametrize("frac", FRACS)
def test_c_activations_equal_the_python_reference(nn, frac):
    wide = np.concatenate([X16, np.array([-(2**31 - 1), -(2**24), 2**24, 2**31 - 1])])
    neg = np.minimum(wide, 0)
    assert np.array_equal(nn.act_q("exp_q15", neg, frac), R.exp_q15(neg, frac))
    assert np.array_equal(nn.act_q("sigmoid_q15", wide, frac), R.sigmoid_q15(wide, frac))
    assert np.array_equal(nn.act_q("tanh_q15", wide, frac), R.tanh_q15(wide, frac))
    assert np.array_equal(nn.act_q("elu_q", X16, frac), R.elu_q(X16, frac))
    assert np.array_equal(nn.act_q("leaky_relu_q", wide), R.leaky_relu_q(wide))


@pytest.mark.toolchain
def test_c_softmax_equals_the_python_reference(nn):
    rng = np.random.default_rng(1)
    for frac in (9, 12):
        for _ in range(200):
            k = 16
            s = rng.integers(-(12 << frac), 12 << frac, size=k)
            mask = rng.random(k) < rng.random()
            want = R.softmax_masked_q15(s[None], mask[None], frac)[0]
            assert np.array_equal(nn.softmax_q15(s, mask, frac), want)
