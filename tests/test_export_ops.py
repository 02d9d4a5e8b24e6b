"""Per-layer: every firmware/core/nn op, in every scheme, against the Python reference on random
inputs (float schemes to float32 rounding, int8 bit for bit), with weights from the real
quantizer so that the integer parameters are the ones an export produces."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from swarmform.export import reference as R
from swarmform.export.quantize import quantize
from swarmform.spec.features import EDGE_DIM, K_MAX
from swarmform.trainer.actor import Actor

pytestmark = pytest.mark.toolchain
H = 32
RANGES = {"node": 4.0, "edge": 6.0, "enc1": 5.0, "enc2": 5.0, "msg0": 6.0, "score1": 8.0, "gat1": 6.0,
          "msg1": 6.0, "score2": 8.0, "gat2": 6.0, "gate_r": 8.0, "gate_z": 8.0, "gate_n": 8.0, "mu": 3.0}


@pytest.fixture(scope="module")
def nn():
    from tools import require

    require("gcc")
    from nn_ops import NNLib

    return NNLib()


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(3)
    actor = Actor()
    with torch.no_grad():
        for p in actor.parameters():
            p.normal_(0.0, 0.4)
    return {s: quantize(actor, s, RANGES if s == "int8" else None) for s in ("f32", "w8a32", "int8")}


def _masks(rng):
    full = np.ones(K_MAX, bool)
    none = np.zeros(K_MAX, bool)
    return [full, none, rng.random(K_MAX) < 0.5, np.eye(K_MAX, dtype=bool)[K_MAX - 1]]


def _close(got, want, tol=2e-5):
    np.testing.assert_allclose(got, want, rtol=tol, atol=tol * max(1.0, float(np.abs(want).max())))


# ---- float activations ------------------------------------------------------------------------
def test_float_activations(nn):
    x = np.linspace(-12, 12, 2001)
    _close(nn.elu_f32(x), R.elu_f(x), 1e-6)
    for v in (-30.0, -3.0, -1e-4, 0.0, 2.5, 30.0):
        assert nn.lib.nn_sigmoid_f32(v) == pytest.approx(1 / (1 + np.exp(-v)), rel=1e-6, abs=1e-7)
        assert nn.lib.nn_tanh_f32(v) == pytest.approx(np.tanh(v), rel=1e-6, abs=1e-7)
    rng = np.random.default_rng(0)
    for mask in _masks(rng):
        s = rng.normal(0, 5, K_MAX)
        _close(nn.softmax_f32(s, mask), R.softmax_masked_f(s, mask), 1e-6)


# ---- dense --------------------------------------------------------------------------------------
@pytest.mark.parametrize("layer", ["enc1", "gat1_u", "gru_ih", "head"])
def test_dense_every_scheme(nn, models, layer):
    rng = np.random.default_rng(1)
    f32, w8, q = models["f32"].arrays, models["w8a32"].arrays, models["int8"].arrays
    n_in = f32[f"{layer}_w"].shape[1]
    has_b = f"{layer}_b" in f32
    for _ in range(20):
        x = rng.normal(0, 2, n_in)
        want = R.dense_f(f32[f"{layer}_w"].astype(np.float64), f32.get(f"{layer}_b"), x)
        _close(nn.dense_f32(f32[f"{layer}_w"], f32.get(f"{layer}_b"), x), want)
        wd = w8[f"{layer}_w"].astype(np.float64) * w8[f"{layer}_scale"].astype(np.float64)[:, None]
        want = R.dense_f(wd, w8[f"{layer}_b"].astype(np.float64) if has_b else None, x)
        _close(nn.dense_w8a32(w8[f"{layer}_w"], w8[f"{layer}_scale"], w8.get(f"{layer}_b"), x), want)
        xq = rng.integers(-32767, 32768, n_in)  # the whole int16 range, saturation corners included
        args = (q[f"{layer}_w"], q.get(f"{layer}_b"), q[f"{layer}_mult"], q[f"{layer}_shift"])
        assert np.array_equal(nn.dense_int8(*args, xq), R.dense_q(*args, xq))


# ---- graph attention -----------------------------------------------------------------------------
@pytest.mark.parametrize("prefix", ["gat1", "gat2"])
def test_gat_receive_every_scheme(nn, models, prefix):
    rng = np.random.default_rng(2)
    f, w8, q = models["f32"].arrays, models["w8a32"].arrays, models["int8"].arrays
    fr = models["int8"].fracs
    ref_f, ref_w = R.FloatReference(models["f32"]), R.FloatReference(models["w8a32"])
    msg, score, out = {"gat1": ("msg0", "score1", "gat1"), "gat2": ("msg1", "score2", "gat2")}[prefix]
    for mask in _masks(rng) * 3:
        m_own, m_nbr = rng.normal(0, 1, H), rng.normal(0, 1, (K_MAX, H))
        edge = rng.normal(0, 1, (K_MAX, EDGE_DIM))
        got_f = nn.gat_f32(f[f"{prefix}_u_w"], f[f"{prefix}_a_dst"], f[f"{prefix}_a_src"],
                           f[f"{prefix}_u_a"], m_own, m_nbr, edge, mask)
        got_w = nn.gat_w8a32(w8[f"{prefix}_u_w"], w8[f"{prefix}_u_scale"], w8[f"{prefix}_a_dst"],
                             w8[f"{prefix}_a_src"], w8[f"{prefix}_u_a"], w8[f"{prefix}_a_scale"],
                             m_own, m_nbr, edge, mask)
        for ref, got in ((ref_f, got_f), (ref_w, got_w)):
            _close(got, ref._gat(prefix, m_own[None], m_nbr[None], edge[None], mask[None])[0])
        mq = rng.integers(-(6 << fr[msg]), 6 << fr[msg], H)
        nq = rng.integers(-(6 << fr[msg]), 6 << fr[msg], (K_MAX, H))
        eq = rng.integers(-(6 << fr["edge"]), 6 << fr["edge"], (K_MAX, EDGE_DIM))
        if rng.random() < 0.3:  # edges at the ends of their 19-bit range (the split sums in gat_int8.c)
            eq = rng.choice([-(2**18 - 1), 2**18 - 1, -1, 0, 255, -256], (K_MAX, EDGE_DIM))
        params = (q[f"{prefix}_u_w"], q[f"{prefix}_u_mult"], q[f"{prefix}_u_shift"], q[f"{prefix}_a_dst"],
                  q[f"{prefix}_a_src"], q[f"{prefix}_u_a"], q[f"{prefix}_a_mult"],
                  q[f"{prefix}_a_shift"], fr[msg], fr[score], fr[out])
        want = R.gat_receive_q(*params, mq[None], nq[None], eq[None], mask[None])[0]
        got = nn.gat_int8(*params, mq, nq, eq, mask)
        assert np.array_equal(got, want)


def test_gat_of_a_robot_alone_is_elu_of_its_own_message(nn, models):
    f = models["f32"].arrays
    m_own = np.linspace(-2, 2, H)
    got = nn.gat_f32(f["gat1_u_w"], f["gat1_a_dst"], f["gat1_a_src"], f["gat1_u_a"], m_own,
                     np.full((K_MAX, H), 7.0), np.full((K_MAX, EDGE_DIM), 3.0), np.zeros(K_MAX, bool))
    _close(got, R.elu_f(m_own), 1e-6)


# ---- GRU ------------------------------------------------------------------------------------------
def test_gru_every_scheme(nn, models):
    rng = np.random.default_rng(4)
    f, w8, q = models["f32"].arrays, models["w8a32"].arrays, models["int8"].arrays
    ref_f, ref_w = R.FloatReference(models["f32"]), R.FloatReference(models["w8a32"])
    gates = tuple(models["int8"].fracs[k] for k in ("gate_r", "gate_z", "gate_n"))
    for _ in range(30):
        x, h = rng.normal(0, 1.5, H), np.tanh(rng.normal(0, 1, H))
        for ref, got in (
            (ref_f, nn.gru_f32(f["gru_ih_w"], f["gru_hh_w"], f["gru_ih_b"], f["gru_hh_b"], x, h)),
            (ref_w, nn.gru_w8a32(w8["gru_ih_w"], w8["gru_hh_w"], w8["gru_ih_scale"], w8["gru_hh_scale"],
                                 w8["gru_ih_b"], w8["gru_hh_b"], x, h))):
            p = ref.p
            _close(got, R.gru_f(p["gru_ih_w"], p["gru_hh_w"], p["gru_ih_b"], p["gru_hh_b"], x, h))
        xq = rng.integers(-32767, 32768, H)
        hq = rng.integers(-32767, 32768, H)
        params = (q["gru_ih_w"], q["gru_hh_w"], q["gru_ih_b"], q["gru_hh_b"], q["gru_ih_mult"],
                  q["gru_hh_mult"], q["gru_ih_shift"], q["gru_hh_shift"], gates)
        assert np.array_equal(nn.gru_int8(*params, xq, hq), R.gru_q(*params, xq[None], hq[None])[0])

