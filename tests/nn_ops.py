"""firmware/core/nn's ops one at a time through ctypes (NNLib), for the per-layer tests: the C
kernels against export/reference.py, op by op.  The product calls only whole stages
(toolchain/host.py PolicyLib); this and its harness, tests/native/host_ops.c, are the tests' own."""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from swarmform.toolchain.host import CORE, compile_shared, nn_sources, pack_int8

HERE = Path(__file__).resolve().parent


def _p(a: np.ndarray):
    return a.ctypes.data_as(ctypes.c_void_p)


def _c(a, dtype) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=dtype)


class _GatF32(ctypes.Structure):
    _fields_ = [("hidden", ctypes.c_int), ("edge_dim", ctypes.c_int), ("u", ctypes.c_void_p),
                ("a_dst", ctypes.c_void_p), ("a_src", ctypes.c_void_p), ("u_a", ctypes.c_void_p)]


class _GatW8(ctypes.Structure):
    _fields_ = [("hidden", ctypes.c_int), ("edge_dim", ctypes.c_int), ("u", ctypes.c_void_p),
                ("u_scale", ctypes.c_void_p), ("a_dst", ctypes.c_void_p), ("a_src", ctypes.c_void_p),
                ("u_a", ctypes.c_void_p), ("a_scale", ctypes.c_void_p)]


class _GatQ(ctypes.Structure):
    _fields_ = [("hidden", ctypes.c_int), ("edge_dim", ctypes.c_int), ("u", ctypes.c_void_p),
                ("u_mult", ctypes.c_void_p), ("u_shift", ctypes.c_void_p), ("a_dst", ctypes.c_void_p),
                ("a_src", ctypes.c_void_p), ("u_a", ctypes.c_void_p), ("a_mult", ctypes.c_void_p),
                ("a_shift", ctypes.c_void_p), ("msg_frac", ctypes.c_int), ("score_frac", ctypes.c_int),
                ("out_frac", ctypes.c_int)]


class _GruF32(ctypes.Structure):
    _fields_ = [("hidden", ctypes.c_int), ("in_dim", ctypes.c_int), ("w_ih", ctypes.c_void_p),
                ("w_hh", ctypes.c_void_p), ("b_ih", ctypes.c_void_p), ("b_hh", ctypes.c_void_p)]


class _GruW8(ctypes.Structure):
    _fields_ = [("hidden", ctypes.c_int), ("in_dim", ctypes.c_int), ("w_ih", ctypes.c_void_p),
                ("w_hh", ctypes.c_void_p), ("s_ih", ctypes.c_void_p), ("s_hh", ctypes.c_void_p),
                ("b_ih", ctypes.c_void_p), ("b_hh", ctypes.c_void_p)]


class _GruQ(ctypes.Structure):
    _fields_ = [("hidden", ctypes.c_int), ("in_dim", ctypes.c_int), ("w_ih", ctypes.c_void_p),
                ("w_hh", ctypes.c_void_p), ("b_ih", ctypes.c_void_p), ("b_hh", ctypes.c_void_p),
                ("m_ih", ctypes.c_void_p), ("m_hh", ctypes.c_void_p), ("s_ih", ctypes.c_void_p),
                ("s_hh", ctypes.c_void_p), ("gate_frac", ctypes.c_int * 3)]


F32, I8, I16, I32, U8 = np.float32, np.int8, np.int16, np.int32, np.uint8



class NNLib:
    """firmware/core/nn built alone with tests/native/host_ops.c; each method runs one op on one
    board's inputs."""

    def __init__(self):
        path = compile_shared([*nn_sources(), HERE / "native" / "host_ops.c"], [CORE], "nn")
        self.lib = ctypes.CDLL(str(path))
        for fn in ("nn_sigmoid_f32", "nn_tanh_f32"):
            getattr(self.lib, fn).restype = ctypes.c_float
            getattr(self.lib, fn).argtypes = [ctypes.c_float]

    # activations
    def act_q(self, name: str, x: np.ndarray, frac: int | None = None) -> np.ndarray:
        x = _c(x, I32)
        y = np.zeros_like(x)
        if name == "leaky_relu_q":
            self.lib.host_leaky_relu_q(_p(x), x.size, _p(y))
        else:
            getattr(self.lib, f"host_{name}")(_p(x), x.size, frac, _p(y))
        return y

    def softmax_q15(self, s, mask, frac: int) -> np.ndarray:
        s, mask = _c(s, I32), _c(mask, U8)
        out = np.zeros_like(s)
        self.lib.nn_softmax_masked_q15(_p(s), _p(mask), s.size, frac, _p(out))
        return out

    def elu_f32(self, x) -> np.ndarray:
        x = np.array(x, F32)
        self.lib.nn_elu_f32(_p(x), x.size)
        return x

    def softmax_f32(self, s, mask) -> np.ndarray:
        s, mask = np.array(s, F32), _c(mask, U8)
        self.lib.nn_softmax_masked_f32(_p(s), _p(mask), s.size)
        return s

    # dense
    def dense_f32(self, w, b, x) -> np.ndarray:
        w, x = _c(w, F32), _c(x, F32)
        b = None if b is None else _c(b, F32)
        y = np.zeros(w.shape[0], F32)
        self.lib.nn_dense_f32(_p(w), None if b is None else _p(b), w.shape[0], w.shape[1], _p(x), _p(y))
        return y

    def dense_w8a32(self, w, scale, b, x) -> np.ndarray:
        w, scale, x = _c(w, I8), _c(scale, F32), _c(x, F32)
        b = None if b is None else _c(b, F32)
        y = np.zeros(w.shape[0], F32)
        self.lib.nn_dense_w8a32(_p(w), _p(scale), None if b is None else _p(b), w.shape[0], w.shape[1],
                                _p(x), _p(y))
        return y

    def dense_int8(self, w, b, mult, shift, x) -> np.ndarray:
        """w: the int8 [out][in] matrix, packed here as policy_model.c holds it (pack_int8)."""
        n_out, n_in = np.shape(w)
        w, mult, shift, x = pack_int8(_c(w, I8)), _c(mult, I32), _c(shift, U8), _c(x, I16)
        b = None if b is None else _c(b, I32)
        y = np.zeros(n_out, I32)
        self.lib.nn_dense_int8(_p(w), None if b is None else _p(b), _p(mult), _p(shift), n_out, n_in,
                               _p(x), _p(y))
        return y

    # graph attention
    def gat_f32(self, u, a_dst, a_src, u_a, m_own, m_nbr, edge, mask) -> np.ndarray:
        keep = [_c(v, F32) for v in (u, a_dst, a_src, u_a)]
        p = _GatF32(u.shape[0], u.shape[1], *(_p(v) for v in keep))
        return self._gat(self.lib.nn_gat_receive_f32, p, F32, m_own, m_nbr, edge, mask)

    def gat_w8a32(self, u, u_scale, a_dst, a_src, u_a, a_scale, m_own, m_nbr, edge, mask):
        keep = [_c(u, I8), _c(u_scale, F32), _c(a_dst, I8), _c(a_src, I8), _c(u_a, I8),
                _c(a_scale, F32)]
        p = _GatW8(u.shape[0], u.shape[1], *(_p(v) for v in keep))
        return self._gat(self.lib.nn_gat_receive_w8a32, p, F32, m_own, m_nbr, edge, mask)

    def gat_int8(self, u, u_mult, u_shift, a_dst, a_src, u_a, a_mult, a_shift, msg_frac,
                 score_frac, out_frac, m_own, m_nbr, edge, mask):
        keep = [pack_int8(_c(u, I8)), _c(u_mult, I32), _c(u_shift, U8), _c(a_dst, I8), _c(a_src, I8),
                _c(u_a, I8), _c(a_mult, I32), _c(a_shift, U8)]
        p = _GatQ(u.shape[0], u.shape[1], *(_p(v) for v in keep), msg_frac, score_frac, out_frac)
        return self._gat(self.lib.nn_gat_receive_int8, p, I16, m_own, m_nbr, edge, mask)

    def _gat(self, fn, params, dt, m_own, m_nbr, edge, mask):
        et = I32 if dt == I16 else F32  # int8 scheme: int32 edges (policy.h policy_edge_t)
        m_own, m_nbr, edge, mask = _c(m_own, dt), _c(m_nbr, dt), _c(edge, et), _c(mask, U8)
        k, hid = m_nbr.shape
        h = np.zeros(hid, dt)
        ebar = np.zeros(edge.shape[-1], et)
        score = np.zeros(k, et)
        # the kernels take one pointer per neighbour row (a board points into its cache)
        rows = (ctypes.c_void_p * k)(*(m_nbr.ctypes.data + j * m_nbr.strides[0] for j in range(k)))
        fn(ctypes.byref(params), _p(m_own), rows, _p(edge), _p(mask), k, _p(h), _p(ebar), _p(score))
        return h

    # GRU
    def gru_f32(self, w_ih, w_hh, b_ih, b_hh, x, h) -> np.ndarray:
        keep = [_c(v, F32) for v in (w_ih, w_hh, b_ih, b_hh)]
        p = _GruF32(w_hh.shape[1], w_ih.shape[1], *(_p(v) for v in keep))
        return self._gru(self.lib.nn_gru_f32, p, F32, x, h)

    def gru_w8a32(self, w_ih, w_hh, s_ih, s_hh, b_ih, b_hh, x, h) -> np.ndarray:
        keep = [_c(w_ih, I8), _c(w_hh, I8), *(_c(v, F32) for v in (s_ih, s_hh, b_ih, b_hh))]
        p = _GruW8(w_hh.shape[1], w_ih.shape[1], *(_p(v) for v in keep))
        return self._gru(self.lib.nn_gru_w8a32, p, F32, x, h)

    def gru_int8(self, w_ih, w_hh, b_ih, b_hh, m_ih, m_hh, s_ih, s_hh, gate_frac, x, h) -> np.ndarray:
        keep = [pack_int8(_c(w_ih, I8), 3), pack_int8(_c(w_hh, I8), 3), _c(b_ih, I32), _c(b_hh, I32),
                _c(m_ih, I32), _c(m_hh, I32), _c(s_ih, U8), _c(s_hh, U8)]
        p = _GruQ(w_hh.shape[1], w_ih.shape[1], *(_p(v) for v in keep), (ctypes.c_int * 3)(*gate_frac))
        return self._gru(self.lib.nn_gru_int8, p, I16, x, h)

    def _gru(self, fn, params, dt, x, h):
        x, h = _c(x, dt), np.array(h, dt)
        work = np.zeros_like(h)
        fn(ctypes.byref(params), _p(x), _p(h), _p(work))
        return h
