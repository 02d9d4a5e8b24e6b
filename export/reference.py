"""The Python reference of firmware/core/nn: the same operations, batched over leading axes.

Float schemes compute in float64 from the exported arrays (w8a32: dequantized), so the C float32
code is judged against exact arithmetic on the same weights.  The int8 scheme is integer
arithmetic on numpy int64 in the order the C does it, so C and Python agree bit for bit; it
takes `abits` (stored-activation width) so the int8-versus-int16 choice can be measured on the
same code (the C implements abits = 16 only).

Entry points mirror firmware/core/policy.c: stage_a(node), stage_b(m0_own, m0_nbr, edge, mask),
stage_c(m1_own, m1_nbr, edge, mask, h) -> (action, h').
"""

from __future__ import annotations

import numpy as np

from swarmform.trainer.actor import ATTENTION_SLOPE

from .quantize import ATTENTION, EDGE_BITS, LINEAR, VECTORS, QuantModel

I64 = np.int64
EDGE_QMAX = 2 ** (EDGE_BITS - 1) - 1  # obs.h OBS_EDGE_QMAX
Q15_ONE = 1 << 15
LOG2E_Q30 = 1549082005  # round(log2(e) * 2^30)
LRELU_SLOPE_Q15 = round(ATTENTION_SLOPE * Q15_ONE)  # 6554; nn_consts.h's NN_LEAKY_SLOPE_Q15
EXP2_Q30 = np.array([round(2**30 * 2 ** (-i / 64)) for i in range(65)], dtype=I64)


# ---- float ops --------------------------------------------------------------------------------
def elu_f(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0)))


def sigmoid_f(x):
    return 0.5 * (1 + np.tanh(0.5 * x))


def softmax_masked_f(s, mask):
    s = np.where(mask, s, -np.inf)
    top = np.max(s, axis=-1, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    e = np.where(mask, np.exp(s - top), 0.0)
    tot = e.sum(-1, keepdims=True)
    return np.where(tot > 0, e / np.where(tot > 0, tot, 1), 0.0)


def dense_f(w, b, x):
    y = x @ w.T
    return y if b is None else y + b


def gat_receive_f(u, a_dst, a_src, u_a, m_own, m_nbr, edge, mask):
    """m_own (B, H), m_nbr (B, K, H), edge (B, K, E), mask (B, K) -> (B, H); the folded form
    (nn.h): scores from u_a . e_j, U applied once to ebar = sum_j alpha_j e_j."""
    s = (m_own @ a_dst)[..., None] + m_nbr @ a_src + edge @ u_a
    s = np.where(s >= 0, s, ATTENTION_SLOPE * s)
    alpha = softmax_masked_f(s, mask)
    ebar = np.einsum("...k,...ke->...e", alpha, edge)
    return elu_f(m_own + np.einsum("...k,...kh->...h", alpha, m_nbr) + ebar @ u.T)


def gru_f(w_ih, w_hh, b_ih, b_hh, x, h):
    hid = h.shape[-1]
    gi, gh = x @ w_ih.T + b_ih, h @ w_hh.T + b_hh
    r = sigmoid_f(gi[..., :hid] + gh[..., :hid])
    z = sigmoid_f(gi[..., hid:2 * hid] + gh[..., hid:2 * hid])
    n = np.tanh(gi[..., 2 * hid:] + r * gh[..., 2 * hid:])
    return (1 - z) * n + z * h


class FloatReference:
    """f32 or w8a32, in float64 on the exported (for w8a32: dequantized) weights."""

    def __init__(self, qm: QuantModel):
        a = qm.arrays
        self.p: dict[str, np.ndarray] = {}
        for name, _, b in LINEAR:
            w = a[f"{name}_w"].astype(np.float64)
            if qm.scheme == "w8a32":
                w = w * a[f"{name}_scale"].astype(np.float64)[:, None]
            self.p[f"{name}_w"] = w
            self.p[f"{name}_b"] = None if b is None else a[f"{name}_b"].astype(np.float64)
        for prefix, _ in ATTENTION:
            for i, v in enumerate(VECTORS):
                vec = a[f"{prefix}_{v}"].astype(np.float64)
                if qm.scheme == "w8a32":
                    vec = vec * float(a[f"{prefix}_a_scale"][i])
                self.p[f"{prefix}_{v}"] = vec

    def _gat(self, prefix, m_own, m_nbr, edge, mask):
        p = self.p
        return gat_receive_f(p[f"{prefix}_u_w"], p[f"{prefix}_a_dst"], p[f"{prefix}_a_src"],
                             p[f"{prefix}_u_a"], m_own, m_nbr, edge, mask)

    def stage_a(self, node):
        p = self.p
        h = elu_f(dense_f(p["enc1_w"], p["enc1_b"], node))
        h = elu_f(dense_f(p["enc2_w"], p["enc2_b"], h))
        return dense_f(p["gat1_msg_w"], p["gat1_msg_b"], h)

    def stage_b(self, m0_own, m0_nbr, edge, mask):
        h = self._gat("gat1", m0_own, m0_nbr, edge, mask)
        return dense_f(self.p["gat2_msg_w"], self.p["gat2_msg_b"], h)

    def stage_c(self, m1_own, m1_nbr, edge, mask, h):
        p = self.p
        x = self._gat("gat2", m1_own, m1_nbr, edge, mask)
        h = gru_f(p["gru_ih_w"], p["gru_hh_w"], p["gru_ih_b"], p["gru_hh_b"], x, h)
        return np.tanh(dense_f(p["head_w"], p["head_b"], h)), h


# ---- integer ops (firmware/core/nn/nn_fixed.h, act_int8.c, dense/gat/gru_int8.c) ---------------
def round_shift(x, s):
    """round(x / 2^s), s >= 1 (scalar or array), halves up."""
    x, s = np.asarray(x, I64), np.asarray(s, I64)
    return (x + np.left_shift(I64(1), s - 1)) >> s


def rescale(x, s: int):
    """x * 2^s for either sign of s (nn_rescale)."""
    x = np.asarray(x, I64)
    if s > 0:
        return x * (1 << s)
    if s < 0:
        return round_shift(x, -s)
    return x


def requant(acc, mult, shift):
    return round_shift(np.asarray(acc, I64) * np.asarray(mult, I64), shift)


def mul_q15(a, b):
    return round_shift(np.asarray(a, I64) * np.asarray(b, I64), 15)


def sat(x, qmax: int = 32767):
    return np.clip(x, -qmax, qmax)


def exp_q15(x, frac: int):
    """exp(x / 2^frac) in Q15 for x <= 0 (1.0 for x >= 0): nn_exp_q15."""
    x = np.asarray(x, I64)
    y = ((-x) * LOG2E_Q30 + (1 << 13)) >> 14  # Q(frac + 16)
    whole = y >> (frac + 16)
    n = np.clip(whole, 0, 15)
    r16 = (y - (n << (frac + 16))) >> frac
    idx = np.clip(r16 >> 10, 0, 63)
    w = r16 & 1023
    lo = EXP2_Q30[idx]
    v = lo - (((lo - EXP2_Q30[idx + 1]) * w + 512) >> 10)
    out = (v + np.left_shift(I64(1), 14 + n)) >> (15 + n)
    out = np.where(whole >= 16, 0, out)
    return np.where(x >= 0, Q15_ONE, out)


def _abs_clamped(x, limit: int, frac: int):
    top = limit << frac
    return np.where((x >= top) | (x <= -top), top, np.abs(x))


def sigmoid_q15(x, frac: int):
    x = np.asarray(x, I64)
    e = exp_q15(-_abs_clamped(x, 16, frac), frac)
    d = Q15_ONE + e
    s = ((1 << 30) + d // 2) // d
    return np.where(x < 0, Q15_ONE - s, s)


def tanh_q15(x, frac: int):
    x = np.asarray(x, I64)
    e = exp_q15(-2 * _abs_clamped(x, 8, frac), frac)
    d = Q15_ONE + e
    t = ((Q15_ONE - e) * Q15_ONE + d // 2) // d
    return np.where(x < 0, -t, t)


def elu_q(x, frac: int):
    x = np.asarray(x, I64)
    return np.where(x >= 0, x, rescale(exp_q15(np.minimum(x, 0), frac) - Q15_ONE, frac - 15))


def leaky_relu_q(x):
    x = np.asarray(x, I64)
    return np.where(x >= 0, x, mul_q15(x, LRELU_SLOPE_Q15))


def softmax_masked_q15(s, mask, frac: int):
    s = np.asarray(s, I64)
    any_ = mask.any(-1, keepdims=True)
    top = np.where(mask, s, np.iinfo(I64).min).max(-1, keepdims=True)
    top = np.where(any_, top, 0)
    d = np.maximum(s - top, -(32 << frac))
    e = np.where(mask, exp_q15(d, frac), 0)
    tot = e.sum(-1, keepdims=True)
    alpha = (e * Q15_ONE + tot // 2) // np.maximum(tot, 1)
    return np.where(any_, alpha, 0)


def dense_q(w, b, mult, shift, x):
    acc = np.asarray(x, I64) @ np.asarray(w, I64).T
    if b is not None:
        acc = acc + np.asarray(b, I64)
    return requant(acc, mult, shift)


def gat_receive_q(u, u_mult, u_shift, a_dst, a_src, u_a, a_mult, a_shift, msg_frac, score_frac,
                  out_frac, m_own, m_nbr, edge, mask, qmax=32767):
    """gat_int8.c: edges int32 (EDGE_BITS), U ebar requantized into the message format."""
    m_own, m_nbr, edge = np.asarray(m_own, I64), np.asarray(m_nbr, I64), np.asarray(edge, I64)
    s_dst = requant(m_own @ np.asarray(a_dst, I64), a_mult[0], a_shift[0])
    s = (s_dst[..., None] + requant(m_nbr @ np.asarray(a_src, I64), a_mult[1], a_shift[1])
         + requant(edge @ np.asarray(u_a, I64), a_mult[2], a_shift[2]))
    score = np.where(mask, leaky_relu_q(s), 0)
    alpha = softmax_masked_q15(score, mask, score_frac)
    keep = mask[..., None]
    ebar = round_shift(np.einsum("...k,...ke->...e", alpha, np.where(keep, edge, 0)), 15)
    q = sat(dense_q(u, None, u_mult, u_shift, ebar), qmax)
    acc = np.einsum("...k,...kh->...h", alpha, np.where(keep, m_nbr, 0))
    pre = rescale(m_own + q + round_shift(acc, 15), out_frac - msg_frac)
    return sat(elu_q(pre, out_frac), qmax)


def gru_q(w_ih, w_hh, b_ih, b_hh, m_ih, m_hh, s_ih, s_hh, gate_frac, x, h, state_frac=15,
          qmax=32767):
    hid = h.shape[-1]
    h = np.asarray(h, I64)
    gi = dense_q(w_ih, b_ih, m_ih, s_ih, x)
    gh = dense_q(w_hh, b_hh, m_hh, s_hh, h)
    r = sigmoid_q15(gi[..., :hid] + gh[..., :hid], gate_frac[0])
    z = sigmoid_q15(gi[..., hid:2 * hid] + gh[..., hid:2 * hid], gate_frac[1])
    n = tanh_q15(gi[..., 2 * hid:] + mul_q15(r, gh[..., 2 * hid:]), gate_frac[2])
    n = rescale(n, state_frac - 15)
    return sat(n + mul_q15(z, h - n), qmax)


class IntReference:
    """The int8 scheme: integer in, integer out (features as round(x 2^Q_NODE) etc.)."""

    def __init__(self, qm: QuantModel):
        if qm.scheme != "int8":
            raise ValueError("IntReference reads int8-scheme models")
        self.a, self.f = qm.arrays, qm.fracs
        self.qmax = 2 ** (qm.abits - 1) - 1

    def quantize_node(self, x):
        return sat(np.rint(np.asarray(x, np.float64) * 2.0 ** self.f["node"]), self.qmax).astype(I64)

    def quantize_edge(self, x):  # int32 of EDGE_BITS (obs_quantize_edge)
        return sat(np.rint(np.asarray(x, np.float64) * 2.0 ** self.f["edge"]), EDGE_QMAX).astype(I64)

    def quantize_state(self, h):
        return sat(np.rint(np.asarray(h, np.float64) * 2.0 ** self.f["state"]), self.qmax).astype(I64)

    def _dense(self, name, x):
        a = self.a
        return dense_q(a[f"{name}_w"], a.get(f"{name}_b"), a[f"{name}_mult"], a[f"{name}_shift"], x)

    def _gat(self, prefix, msg, score, out, m_own, m_nbr, edge, mask):
        a, f = self.a, self.f
        return gat_receive_q(a[f"{prefix}_u_w"], a[f"{prefix}_u_mult"], a[f"{prefix}_u_shift"],
                             a[f"{prefix}_a_dst"], a[f"{prefix}_a_src"], a[f"{prefix}_u_a"],
                             a[f"{prefix}_a_mult"], a[f"{prefix}_a_shift"], f[msg], f[score], f[out],
                             m_own, m_nbr, edge, mask, self.qmax)

    def stage_a(self, node_q):
        f = self.f
        h = sat(elu_q(self._dense("enc1", node_q), f["enc1"]), self.qmax)
        h = sat(elu_q(self._dense("enc2", h), f["enc2"]), self.qmax)
        return sat(self._dense("gat1_msg", h), self.qmax)

    def stage_b(self, m0_own, m0_nbr, edge_q, mask):
        h = self._gat("gat1", "msg0", "score1", "gat1", m0_own, m0_nbr, edge_q, mask)
        return sat(self._dense("gat2_msg", h), self.qmax)

    def stage_c(self, m1_own, m1_nbr, edge_q, mask, h_q):
        a, f = self.a, self.f
        x = self._gat("gat2", "msg1", "score2", "gat2", m1_own, m1_nbr, edge_q, mask)
        h = gru_q(a["gru_ih_w"], a["gru_hh_w"], a["gru_ih_b"], a["gru_hh_b"], a["gru_ih_mult"],
                  a["gru_hh_mult"], a["gru_ih_shift"], a["gru_hh_shift"],
                  (f["gate_r"], f["gate_z"], f["gate_n"]), x, h_q, f["state"], self.qmax)
        mu = self._dense("head", h)
        act = sat(rescale(tanh_q15(mu, f["mu"]), f["state"] - 15), self.qmax)
        return act, h


def reference_for(qm: QuantModel):
    return IntReference(qm) if qm.scheme == "int8" else FloatReference(qm)
