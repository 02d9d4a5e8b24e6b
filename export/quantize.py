"""Checkpoint -> the tensors the C reads, in one of three schemes.

  f32    float32 weights as trained
  w8a32  int8 weights, symmetric, one float scale per output channel (per row; one per attention
         vector); float32 biases; activations stay float
  int8   int8 weights as in w8a32; every activation a power-of-two fixed-point format Q f
         (x_real = x / 2^f) chosen from calibrated ranges; biases int32 at their accumulator's
         scale; each row requantized by an integer multiplier and shift

Why power-of-two activation formats with true multipliers for the weights: the weight scales
are per channel and arbitrary, so they need a multiplier; activation formats that are powers of
two make the nonlinearities shift-indexed (act_int8.c), and let the attention sum m_j + U e_j and
the GRU's two gate halves add as plain integers.  With int16 activations the power of two costs
at most one bit of the 15.

Edge features are the exception: int32 of EDGE_BITS = 19 bits.  The policy steers by small spring
features, and at int16 their rounding alone cost as much action error as every weight together;
they feed only dot products of EDGE_DIM terms, so the wider type costs little.

Stored activations are int16 (ACT_BITS = 16), chosen by measurement (see export/README.md):
the same pipeline with int8 activations (abits=8 here; Python reference only) loses an order of
magnitude in action error, mostly at the inputs, whose contract ranges span 0.01..10.

The result is a QuantModel: `arrays` (name -> numpy array, exactly what policy_model.c holds)
and `defines` (the Q formats and scheme macros of policy_model.h).  The Python reference
(export/reference.py) reads the same two dicts, so C and Python cannot drift apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from swarmform.spec.limits import SCHEMES
from swarmform.trainer.actor import Actor

from .errors import ScaleOverflowError

ACT_BITS = 16
HEADROOM = 1.5  # calibrated |x| is scaled by 1.5 before a format is chosen (2.0 cost 30 % more action error)
MAX_FRAC = 24  # finest format the integer activations accept (act_int8.c)

# The linear layers in C order: name, torch weight, torch bias (None: no bias).
LINEAR = (
    ("enc1", "enc1.weight", "enc1.bias"),
    ("enc2", "enc2.weight", "enc2.bias"),
    ("gat1_msg", "gat1.w.weight", "gat1.w.bias"),
    ("gat1_u", "gat1.u.weight", None),
    ("gat2_msg", "gat2.w.weight", "gat2.w.bias"),
    ("gat2_u", "gat2.u.weight", None),
    ("gru_ih", "gru.weight_ih", "gru.bias_ih"),
    ("gru_hh", "gru.weight_hh", "gru.bias_hh"),
    ("head", "head.weight", "head.bias"),
)
ATTENTION = (("gat1", "gat1"), ("gat2", "gat2"))  # C prefix, torch module
VECTORS = ("a_dst", "a_src", "u_a")  # the attention rows the C holds; u_a = U^T a_edge (folded)
EDGE_BITS = 19  # int8 scheme: edge features are int32 of 19 bits (|e| < 2^18), see gat_int8.c

# int8 scheme: the calibrated tensor points and which format each layer reads and writes.
# A format key names a group of tensors that must share one Q format (see calibrate.py).
FORMAT_KEYS = ("node", "edge", "enc1", "enc2", "msg0", "score1", "gat1", "msg1", "score2", "gat2",
               "gate_r", "gate_z", "gate_n", "mu")
LAYER_IO = {  # layer -> (input format, output format); "state" is the fixed Q15 GRU state
    "enc1": ("node", "enc1"), "enc2": ("enc1", "enc2"), "gat1_msg": ("enc2", "msg0"),
    "gat1_u": ("edge", "msg0"), "gat2_msg": ("gat1", "msg1"), "gat2_u": ("edge", "msg1"),
    "gru_ih": ("gat2", "gates"), "gru_hh": ("state", "gates"), "head": ("state", "mu"),
}
ATTN_IO = {"gat1": ("msg0", "score1"), "gat2": ("msg1", "score2")}
ELU_OUT = ("enc1", "enc2", "gat1", "gat2")  # these formats also hold elu's -1 floor
# Formats of int32 values that feed a nonlinearity directly and are never stored as int16 (the
# attention scores, the GRU's gate pre-activations, the head's mu): chosen for PRE_BITS-bit
# signed values, finer than the stored activations.  Their rounding was most of the int8 error
# that is not the weights' (export/README.md).
PRE_ACT = ("score1", "score2", "gate_r", "gate_z", "gate_n", "mu")
PRE_BITS = 22


@dataclass
class QuantModel:
    scheme: str
    arrays: dict[str, np.ndarray]
    defines: dict[str, int | float | str] = field(default_factory=dict)
    fracs: dict[str, int] = field(default_factory=dict)  # int8: format key -> Q frac
    abits: int = ACT_BITS

    @property
    def weight_bytes(self) -> int:
        return int(sum(a.nbytes for a in self.arrays.values()))


# ---- primitives -------------------------------------------------------------------------------
def quantize_rows(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric int8 per output row: w ~= q * scale[row], |q| <= 127.

    Every dequantized weight is within half a step (scale / 2) of the float one.  An all-zero
    row gets scale 1 (its q are all 0 whatever the scale).
    """
    w = np.asarray(w, dtype=np.float64)
    w2 = w.reshape(w.shape[0], -1)
    top = np.abs(w2).max(axis=1)
    scale = np.where(top > 0, top / 127.0, 1.0)
    q = np.clip(np.rint(w2 / scale[:, None]), -127, 127).astype(np.int8)
    return q.reshape(w.shape), scale


def quantize_multiplier(m: float, where: str) -> tuple[int, int]:
    """A positive real multiplier as (mult, shift): m ~= mult / 2^shift, 2^30 <= mult < 2^31.

    The C applies it as round(acc * mult / 2^shift) of the exact 64-bit product (nn_fixed.h
    computes it in 32-bit pieces), so shift must be in [1, 62].
    """
    if not (m > 0 and math.isfinite(m)):
        raise ScaleOverflowError(f"{where}: requantization multiplier {m!r} is not a positive number")
    frac, exp = math.frexp(m)  # m = frac * 2^exp, 0.5 <= frac < 1
    mult = int(round(frac * (1 << 31)))
    if mult == 1 << 31:
        mult //= 2
        exp += 1
    shift = 31 - exp
    if not 1 <= shift <= 62:
        raise ScaleOverflowError(f"{where}: requantization multiplier {m:.3g} needs shift {shift}, "
                                 f"outside [1, 62] (the layer's weight and activation scales are "
                                 f"too far apart for int32 fixed point)")
    return mult, shift


def frac_for(maxabs: float, where: str, abits: int = ACT_BITS, headroom: float = HEADROOM) -> int:
    """The finest Q format whose signed `abits` range holds headroom * maxabs."""
    if not math.isfinite(maxabs):
        raise ScaleOverflowError(f"{where}: calibrated range is {maxabs} (NaN or Inf activations)")
    need = max(maxabs * headroom, 2.0 ** -MAX_FRAC)
    f = math.floor(math.log2(2.0 ** (abits - 1) / need))
    if f < 0:
        raise ScaleOverflowError(
            f"{where}: calibrated activations reach |x| = {maxabs:.4g}, beyond the int{abits} "
            f"fixed-point range (+-{2 ** (abits - 1) - 1} at Q0, with {headroom:g}x headroom)")
    return min(f, MAX_FRAC)


def _tensors(actor: Actor) -> dict[str, np.ndarray]:
    """The float64 tensors the C holds, folded: u_a = U^T a_edge replaces a_edge."""
    sd = {k: v.detach().to(torch.float64).numpy() for k, v in actor.state_dict().items()}
    out = {}
    for name, w, b in LINEAR:
        out[f"{name}_w"] = sd[w]
        if b is not None:
            out[f"{name}_b"] = sd[b]
    for prefix, mod in ATTENTION:
        out[f"{prefix}_a_dst"] = sd[f"{mod}.a_dst"]
        out[f"{prefix}_a_src"] = sd[f"{mod}.a_src"]
        out[f"{prefix}_u_a"] = sd[f"{mod}.u.weight"].T @ sd[f"{mod}.a_edge"]
    return out


def weight_grid(actor: Actor) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The int8 weight grid both quantized schemes share: name -> (q int8, scale per row).

    Every LINEAR weight is quantized per output row.  An attention layer's vectors are rows of
    their own: a_dst and a_src (H each), and the edge term folded to the edge features,
    u_a = U^T a_edge (EDGE_DIM), because the board computes a_edge . (U e_j) as u_a . e_j (one dot
    product of EDGE_DIM per neighbour instead of an H x EDGE_DIM projection).  This is the one
    definition of what "on the grid" means: quantization-aware fine-tuning (export/quant_aware.py)
    snaps a model onto it, so exporting that model loses nothing to weight rounding.
    """
    t = _tensors(actor)
    out = {}
    for name, _, _ in LINEAR:
        out[f"{name}_w"] = quantize_rows(t[f"{name}_w"])
    for prefix, _ in ATTENTION:
        for v in VECTORS:
            q, s = quantize_rows(t[f"{prefix}_{v}"][None])
            out[f"{prefix}_{v}"] = (q[0], s)
    return out


# ---- the three schemes ------------------------------------------------------------------------
def quantize(actor: Actor, scheme: str, ranges: dict[str, float] | None = None,
             abits: int = ACT_BITS, headroom: float = HEADROOM) -> QuantModel:
    """The arrays of one scheme.  int8 needs `ranges` (format key -> calibrated max |x|)."""
    t = _tensors(actor)
    if scheme == "f32":
        return QuantModel(scheme, {k: v.astype(np.float32) for k, v in t.items()},
                          {})
    if scheme == "w8a32":
        grid, arrays = weight_grid(actor), {}
        for name, _, b in LINEAR:
            arrays[f"{name}_w"], s = grid[f"{name}_w"]
            arrays[f"{name}_scale"] = s.astype(np.float32)
            if b is not None:
                arrays[f"{name}_b"] = t[f"{name}_b"].astype(np.float32)
        for prefix, _ in ATTENTION:  # one scale per row: u_a has EDGE_DIM entries, the others H
            for v in VECTORS:
                arrays[f"{prefix}_{v}"] = grid[f"{prefix}_{v}"][0]
            arrays[f"{prefix}_a_scale"] = np.array([grid[f"{prefix}_{v}"][1][0] for v in VECTORS], np.float32)
        return QuantModel(scheme, _c_order(arrays), {})
    if scheme == "int8":
        if ranges is None:
            raise ValueError("the int8 scheme needs calibrated ranges")
        return _quantize_int(t, ranges, abits, headroom)
    raise ValueError(f"unknown scheme {scheme!r}; choose one of {tuple(SCHEMES)}")


def _c_order(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Arrays grouped by layer, in the order the header lists them."""
    order = [n for n, _, _ in LINEAR] + [p for p, _ in ATTENTION]
    return dict(sorted(arrays.items(), key=lambda kv: next(i for i, p in enumerate(order)
                                                           if kv[0].startswith(p + "_"))))


def _quantize_int(t: dict[str, np.ndarray], ranges: dict[str, float], abits: int,
                  headroom: float) -> QuantModel:
    qmax = 2 ** (abits - 1) - 1
    fr = {}
    for key in FORMAT_KEYS:
        if key not in ranges:
            raise ValueError(f"calibration has no range for {key!r}")
        top = max(ranges[key], 1.0) if key in ELU_OUT else ranges[key]
        bits = EDGE_BITS if key == "edge" else (PRE_BITS if key in PRE_ACT else abits)
        fr[key] = frac_for(top, f"activation {key!r}", bits, headroom)
    fr["state"] = abits - 1  # GRU state and action: Q15 (|h| <= 1 by construction)
    gates = (fr["gate_r"], fr["gate_z"], fr["gate_n"])
    arrays: dict[str, np.ndarray] = {}

    edge_qmax = 2 ** (EDGE_BITS - 1) - 1

    def dense(name: str, w: np.ndarray, b: np.ndarray | None, f_in: int, f_out, limit: float,
              in_qmax: int = qmax):
        q, s = quantize_rows(w)
        rows = w.shape[0]
        f_out_row = np.array([f_out(r) for r in range(rows)])
        mult = np.zeros(rows, np.int64)
        shift = np.zeros(rows, np.int64)
        bq = np.zeros(rows, np.int64)
        for r in range(rows):
            where = f"layer {name!r} row {r}"
            if b is not None:
                bq_real = b[r] * 2.0 ** f_in / s[r]
                if abs(bq_real) >= 2 ** 31:
                    raise ScaleOverflowError(
                        f"{where}: bias {b[r]:.4g} is {abs(bq_real):.3g} at its accumulator's scale "
                        f"(weight scale {s[r]:.3g}, input Q{f_in}): does not fit int32")
                bq[r] = int(np.rint(bq_real))
            m = s[r] * 2.0 ** (int(f_out_row[r]) - f_in)
            mult[r], shift[r] = quantize_multiplier(m, where)
            # worst case over every input (int16, or the int32 edges): accumulator, requantized result
            acc_bound = abs(int(bq[r])) + int(np.abs(q[r].astype(np.int64)).sum()) * in_qmax
            if acc_bound >= 2 ** 31:
                raise ScaleOverflowError(f"{where}: the int32 accumulator can reach {acc_bound} "
                                         f"(|bias| + sum |w| x {in_qmax})")
            if acc_bound * m >= limit:
                raise ScaleOverflowError(f"{where}: requantized output can reach {acc_bound * m:.3g}, "
                                         f"beyond {limit:.3g}")
        return q, s, bq.astype(np.int32), mult.astype(np.int32), shift.astype(np.uint8)

    for name, _, b in LINEAR:
        src, dst = LAYER_IO[name]
        f_in = fr[src]
        hidden = t[f"{name}_w"].shape[0] // 3
        if dst == "gates":
            f_out = lambda r, hidden=hidden: gates[r // hidden]  # noqa: E731  (rows are r, z, n)
            limit = 2.0 ** 30  # input half + hidden half are added
        else:
            f_out = lambda r, dst=dst: fr[dst]  # noqa: E731
            limit = 2.0 ** 31
        q, _, bq, mult, shift = dense(name, t[f"{name}_w"], t.get(f"{name}_b") if b else None,
                                      f_in, f_out, limit, edge_qmax if src == "edge" else qmax)
        arrays[f"{name}_w"] = q
        if b is not None:
            arrays[f"{name}_b"] = bq
        arrays[f"{name}_mult"] = mult
        arrays[f"{name}_shift"] = shift
    for prefix, _ in ATTENTION:
        src, dst = ATTN_IO[prefix]
        mults, shifts = [], []
        for v in VECTORS:  # a_dst, a_src read messages; u_a reads the int32 edges
            f_in, in_qmax = (fr["edge"], edge_qmax) if v == "u_a" else (fr[src], qmax)
            q, _, _, mult, shift = dense(f"{prefix}_{v}", t[f"{prefix}_{v}"][None], None, f_in,
                                         lambda r, dst=dst: fr[dst], 2.0 ** 29, in_qmax)  # 3 terms added
            arrays[f"{prefix}_{v}"] = q[0]
            mults.append(mult[0])
            shifts.append(shift[0])
        arrays[f"{prefix}_a_mult"] = np.array(mults, np.int32)
        arrays[f"{prefix}_a_shift"] = np.array(shifts, np.uint8)
        out = {"gat1": "gat1", "gat2": "gat2"}[prefix]
        step = fr[out] - fr[src]
        if step > 14:  # gat_int8.c scales m_own + sum alpha m + U ebar (< 3 x 2^15) by 2^step in int32
            raise ScaleOverflowError(f"layer {prefix!r}: output format Q{fr[out]} is {step} bits finer "
                                     f"than its message format Q{fr[src]} (at most 14)")
    defines = {"POLICY_ACT_BITS": abits}
    for key in (*FORMAT_KEYS, "state"):
        defines[f"POLICY_Q_{key.upper()}"] = fr[key]
    return QuantModel("int8", _c_order(arrays), defines, fr, abits)


def dequantize_rows(q: np.ndarray, scale: np.ndarray) -> np.ndarray:
    return q.astype(np.float64).reshape(q.shape[0], -1) * np.asarray(scale, np.float64)[:, None]
