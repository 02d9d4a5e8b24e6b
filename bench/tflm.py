"""TensorFlow Lite Micro's integer kernels beside swarmform's int8 export, on the same weights and inputs.

What is compared, why the comparison is fair and what differs, and what each column means:
docs/tflm.md.

Needs TensorFlow and TFLM, which are not project dependencies:

    pip install tensorflow-cpu tflite-micro
    python bench/tflm.py [--model models/n10.pt] [--json OUT] [--calib 8]
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import importlib
import json
import os
import re
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from swarmform.export import footprint
from swarmform.export.errors import ScaleOverflowError
from swarmform.export.quantize import quantize
from swarmform.export.reference import reference_for
from swarmform.export.rollout import CALIB_SEED_BASE, PARITY_SEED_BASE, calibrate, reference_step, rollouts
from swarmform.export.verify import ref_tick
from swarmform.hil_sim.templates import resolve
from swarmform.spec.world import horizon_for
from swarmform.trainer.actor import ATTENTION_SLOPE
from swarmform.trainer.checkpoint import load_model

PARITY_EVERY = 25  # verify's recording interval for the parity inputs
PARITY_EPISODES = 8  # verify's default parity episode count
# Masked scores get -MASK_OFFSET before the softmax.  The real scores stay within a few units, so
# exp(-MASK_OFFSET + spread) leaks nothing measurable into it (the float check shows the graphs
# matching torch to ~1e-6), while the score tensor's quantization range grows by MASK_OFFSET
# rather than by 1e9, which would leave int16 (let alone int8) no resolution for the real scores.
MASK_OFFSET = 32.0
FLOAT_BOUND = 1e-4  # float TFLite vs torch, verify's C f32 bound: past it the graphs are not the actor
ARENA_ALIGN = 16  # TFLM aligns arena allocations to 16 bytes; the arena search steps by that
tf = None  # tensorflow, imported by need() so that --help and the error message work without it
tflm_runtime = None


def need() -> None:
    """Import tensorflow and tflite_micro, or exit with one line naming the missing module."""
    global tf, tflm_runtime
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    for name in ("tensorflow", "tflite_micro"):
        try:
            with quiet():
                mod = importlib.import_module(name)
        except ImportError as exc:
            missing = exc.name or name
            via = "" if missing == name else f", needed by {name}"
            raise SystemExit(f"bench/tflm.py: missing module '{missing}'{via} (not a project dependency): "
                             "pip install tensorflow-cpu tflite-micro") from None
        if name == "tensorflow":
            tf = mod
        else:
            tflm_runtime = mod.runtime  # tflite_micro.python.tflite_micro.runtime, re-exported
    tf.config.threading.set_intra_op_parallelism_threads(1)
    tf.config.threading.set_inter_op_parallelism_threads(1)
    tf.get_logger().setLevel("ERROR")
    warnings.filterwarnings("ignore", module="tensorflow")


_LIBC = ctypes.CDLL(None)


@contextlib.contextmanager
def quiet():
    """Send fds 1 and 2 to a temporary file: the C++ converter and TFLM print there, past Python's
    sys.stdout.  Yields a list that holds, once the block ends, what was printed; on an error
    the last of it is shown."""
    said: list[str] = []
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    failed = False
    with tempfile.TemporaryFile(mode="w+b") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            yield said
        except BaseException:
            failed = True
            raise
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            _LIBC.fflush(None)  # C stdio buffers what TFLM printf'd into a file: out with it, here
            for fd, dup in zip((1, 2), saved, strict=True):
                os.dup2(dup, fd)
                os.close(dup)
            log.seek(0)
            said.extend(ln for ln in log.read().decode(errors="replace").splitlines() if ln.strip())
            if failed and said:
                print("\n".join(said[-15:]), file=sys.stderr)


# ---- the actor as TensorFlow graphs -------------------------------------------------------------
def float_weights(actor) -> dict[str, np.ndarray]:
    """The actor's tensors as float32 numpy, torch layout (nn.Linear: [out, in])."""
    return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in actor.state_dict().items()}


class Graphs:
    """The three per-board stages as tf functions of batch-1 tensors, weights as constants.

    Constants (not variables) so that the converter sees every MatMul as a FULLY_CONNECTED with
    constant weights, which it quantizes per output channel like swarmform's per-row scales."""

    def __init__(self, w: dict[str, np.ndarray], k: int, elu: str):
        self.w, self.k, self.elu_kind = w, k, elu
        self.hidden = w["enc1.weight"].shape[0]
        self.node_dim = w["enc1.weight"].shape[1]
        self.edge_dim = w["gat1.u.weight"].shape[1]

    def dense(self, x, name: str):
        """nn.Linear `name` (torch [out, in] weight) applied to rows x."""
        return tf.matmul(x, tf.constant(self.w[f"{name}.weight"].T)) + tf.constant(self.w[f"{name}.bias"])

    def elu(self, x):
        if self.elu_kind == "float":
            return tf.nn.elu(x)
        # elu(x) = relu(x) + exp(y) - 1 with y = min(x, 0), and exp(y) - 1 = 2t / (1 - t) with
        # t = tanh(y / 2), exactly; 1 / (1 - t) is taken as rsqrt(1 - t)^2 because TFLM has
        # integer TANH and RSQRT but neither integer EXP nor integer DIV.
        t = tf.tanh(0.5 * tf.minimum(x, 0.0))
        r = tf.math.rsqrt(1.0 - t)
        return tf.nn.relu(x) + (2.0 * t) * (r * r)

    def gat_receive(self, prefix: str, m_own, m_nbr, edge, mask):
        """EdgeGAT.receive for one board: m_own (1, H), m_nbr (K, H), edge (K, E), mask (1, K)."""
        w, k = self.w, self.k
        q = tf.matmul(edge, tf.constant(w[f"{prefix}.u.weight"].T))  # (K, H), no bias
        s_dst = tf.matmul(m_own, tf.constant(w[f"{prefix}.a_dst"][:, None]))  # (1, 1)
        s_nbr = (tf.matmul(m_nbr, tf.constant(w[f"{prefix}.a_src"][:, None]))
                 + tf.matmul(q, tf.constant(w[f"{prefix}.a_edge"][:, None])))  # (K, 1)
        score = tf.nn.leaky_relu(tf.reshape(s_nbr, (1, k)) + s_dst, ATTENTION_SLOPE)
        score = score + (mask - 1.0) * MASK_OFFSET
        alpha = tf.nn.softmax(score, axis=-1) * mask  # a robot alone attends to no one
        return self.elu(m_own + tf.matmul(alpha, m_nbr + q))

    def stage_a(self, node):
        h0 = self.elu(self.dense(self.elu(self.dense(node, "enc1")), "enc2"))
        return self.dense(h0, "gat1.w")

    def stage_b(self, m0_own, m0_nbr, edge, mask):
        return self.dense(self.gat_receive("gat1", m0_own, m0_nbr, edge, mask), "gat2.w")

    def stage_c(self, m1_own, m1_nbr, edge, mask, h):
        x = self.gat_receive("gat2", m1_own, m1_nbr, edge, mask)
        hid, w = self.hidden, self.w

        def lin(v, which, gate):  # one gate's rows of torch's GRUCell weights (gate order r, z, n)
            rows = slice(gate * hid, (gate + 1) * hid)
            return (tf.matmul(v, tf.constant(w[f"gru.weight_{which}"][rows].T))
                    + tf.constant(w[f"gru.bias_{which}"][rows]))

        r = tf.sigmoid(lin(x, "ih", 0) + lin(h, "hh", 0))
        z = tf.sigmoid(lin(x, "ih", 1) + lin(h, "hh", 1))
        n = tf.tanh(lin(x, "ih", 2) + r * lin(h, "hh", 2))
        h_new = n + z * (h - n)  # = (1 - z) n + z h
        return tf.tanh(self.dense(h_new, "head")), h_new

    def specs(self, stage: str):
        hid, k, e = self.hidden, self.k, self.edge_dim
        shapes = {"a": [("node", (1, self.node_dim))],
                  "b": [("m0_own", (1, hid)), ("m0_nbr", (k, hid)), ("edge", (k, e)), ("mask", (1, k))],
                  "c": [("m1_own", (1, hid)), ("m1_nbr", (k, hid)), ("edge", (k, e)), ("mask", (1, k)),
                        ("h", (1, hid))]}[stage]
        return [tf.TensorSpec(s, tf.float32, name=nm) for nm, s in shapes]

    def concrete(self, stage: str):
        fn = tf.function(getattr(self, f"stage_{stage}"), input_signature=self.specs(stage))
        return fn, fn.get_concrete_function()


# ---- per-board inputs ---------------------------------------------------------------------------
def board_inputs(b, m0: np.ndarray, m1: np.ndarray) -> dict[str, list[np.ndarray]]:
    """Per stage, per board, the float inputs in model order, with the given messages exchanged."""
    mask = b.mask.numpy()
    keep = mask[..., None]
    nbr = b.nbr.numpy()
    edge = b.edge.numpy().astype(np.float32)
    maskf = mask.astype(np.float32)[:, None, :]  # (B, 1, K)
    m0n = np.where(keep, m0[nbr], 0).astype(np.float32)
    m1n = np.where(keep, m1[nbr], 0).astype(np.float32)
    return {"a": [b.node.numpy()[:, None, :]],
            "b": [m0[:, None, :], m0n, edge, maskf],
            "c": [m1[:, None, :], m1n, edge, maskf, b.h.numpy()[:, None, :]]}


def calibration_set(actor, n: int, templates, episodes: int, cap: int, rng) -> dict[str, list[np.ndarray]]:
    """Representative inputs of each stage, torch float messages, from the calibration rollouts.

    Every tick of the same rollouts swarmform's calibrate() reads (CALIB_SEED_BASE, `episodes`,
    the full horizon); more than `cap` board-ticks are thinned to `cap` uniformly at random,
    since TFLite's calibrator runs each sample through its float interpreter one at a time."""
    ticks = []
    for b in rollouts(actor, n, templates, episodes, CALIB_SEED_BASE, horizon_for(n)):
        r = reference_step(actor, b)
        ticks.append((b, r.m0.numpy(), r.m1.numpy()))
    sizes = [b.size for b, _, _ in ticks]
    total = sum(sizes)
    pick = np.zeros(total, bool)
    pick[rng.choice(total, cap, replace=False) if total > cap else slice(None)] = True
    parts: dict[str, list[list[np.ndarray]]] = {"a": [], "b": [], "c": []}
    for (b, m0, m1), rows in zip(ticks, np.split(pick, np.cumsum(sizes)[:-1]), strict=True):
        for st, arrs in board_inputs(b, m0, m1).items():  # the whole tick: gathering needs it
            parts[st].append([a[rows] for a in arrs])
    return {st: [np.concatenate(col) for col in zip(*cols, strict=True)] for st, cols in parts.items()}


# ---- conversion ---------------------------------------------------------------------------------
SCHEMES = {  # name -> (activation type, ELU kind)
    "tflm 16x8 int ELU": ("int16", "int"),
    "tflm 16x8 float ELU": ("int16", "float"),
    "tflm int8 int ELU": ("int8", "int"),
    "tflm int8 float ELU": ("int8", "float"),
}


def convert(graphs: Graphs, stage: str, act: str | None, rep: list[np.ndarray] | None) -> bytes:
    """One stage as a .tflite flatbuffer: float (act None) or full-integer PTQ with integer I/O."""
    fn, cf = graphs.concrete(stage)
    conv = tf.lite.TFLiteConverter.from_concrete_functions([cf], fn)
    if act is not None:
        conv.optimizations = [tf.lite.Optimize.DEFAULT]
        count = rep[0].shape[0]
        conv.representative_dataset = lambda: ([a[i] for a in rep] for i in range(count))
        ops = tf.lite.OpsSet
        if act == "int16":
            conv.target_spec.supported_ops = [ops.EXPERIMENTAL_TFLITE_BUILTINS_ACTIVATIONS_INT16_WEIGHTS_INT8]
            if graphs.elu_kind == "float":  # lets the converter keep ELU in float (no int16 ELU)
                conv.target_spec.supported_ops.append(ops.TFLITE_BUILTINS)
        else:
            conv.target_spec.supported_ops = [ops.TFLITE_BUILTINS_INT8]
        # integer in and out: the models exchange integers, as boards would over the radio
        conv.inference_input_type = conv.inference_output_type = tf.int16 if act == "int16" else tf.int8
    with quiet():
        return conv.convert()


def model_facts(blob: bytes) -> dict:
    """Ops, float ops (ops computing in float32, conversions aside) and constant bytes."""
    with quiet(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ip = tf.lite.Interpreter(model_content=blob)
        tensors = {t["index"]: t for t in ip.get_tensor_details()}
        ops = ip._get_ops_details()  # the only public-ish op listing in tf.lite
    float_ops = sorted({o["op_name"] for o in ops if o["op_name"] != "DEQUANTIZE"
                        and any(tensors[i]["dtype"] == np.float32 for i in o["outputs"])})
    model = tflm_runtime.convert_bytearray_to_object(bytearray(blob))
    const = sum(len(b.data) for b in model.buffers if b.data is not None)
    return {"ops": sorted({o["op_name"] for o in ops}), "float_ops": float_ops, "const_bytes": int(const)}


# ---- running ------------------------------------------------------------------------------------
class Stage:
    """One .tflite model in TFLM (or tf.lite where TFLM cannot run it), float in and float out:
    inputs are quantized with the model's own input scale, outputs dequantized with its own."""

    def __init__(self, blob: bytes):
        self.runtime = "tflm"
        try:
            self.arena = smallest_arena(blob)
            with quiet():
                self.ip = tflm_runtime.Interpreter.from_bytes(blob, arena_size=self.arena)
                self.ip.invoke()
            self.recorded = recorded_arena(self.ip)
            self._in = [self.ip.get_input_details(i) for i in range(self._count(blob, "inputs"))]
            self._out = [self.ip.get_output_details(i) for i in range(self._count(blob, "outputs"))]
        except (RuntimeError, ValueError) as exc:  # an op TFLM lacks: say so, run it in tf.lite
            self.runtime, self.arena, self.recorded = "tf.lite", None, {}
            self.why = str(exc).splitlines()[0][:120]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.ip = tf.lite.Interpreter(model_content=blob, num_threads=1)
            self.ip.allocate_tensors()
            self._in, self._out = self.ip.get_input_details(), self.ip.get_output_details()

    @staticmethod
    def _count(blob: bytes, what: str) -> int:
        model = tflm_runtime.convert_bytearray_to_object(bytearray(blob))
        return len(getattr(model.subgraphs[0], what))

    @staticmethod
    def _quant(d, x: np.ndarray) -> np.ndarray:
        if d["dtype"] == np.float32:
            return x.astype(np.float32).reshape(d["shape"])
        qp = d["quantization_parameters"]
        info = np.iinfo(d["dtype"])
        q = np.rint(x / qp["scales"][0]) + qp["zero_points"][0]
        return np.clip(q, info.min, info.max).astype(d["dtype"]).reshape(d["shape"])

    @staticmethod
    def _dequant(d, q: np.ndarray) -> np.ndarray:
        if d["dtype"] == np.float32:
            return q.astype(np.float64)
        qp = d["quantization_parameters"]
        return (q.astype(np.float64) - qp["zero_points"][0]) * qp["scales"][0]

    def __call__(self, *xs: np.ndarray) -> list[np.ndarray]:
        if self.runtime == "tflm":
            for i, (d, x) in enumerate(zip(self._in, xs, strict=True)):
                self.ip.set_input(self._quant(d, x), i)
            self.ip.invoke()
            return [self._dequant(d, self.ip.get_output(i)) for i, d in enumerate(self._out)]
        for d, x in zip(self._in, xs, strict=True):
            self.ip.set_tensor(d["index"], self._quant(d, x))
        self.ip.invoke()
        return [self._dequant(d, self.ip.get_tensor(d["index"])) for d in self._out]


def _arena_try(blob: bytes, size: int) -> str | None:
    """None if TFLM allocates and runs the model in an arena of `size` bytes, else what it said."""
    with quiet() as said:
        try:
            ip = tflm_runtime.Interpreter.from_bytes(blob, arena_size=size)  # allocates here
            ip.invoke()  # zero inputs: also proves the kernels' scratch fits
            return None
        except RuntimeError as exc:
            err = str(exc)
    return "; ".join(said[-2:]) or err


def smallest_arena(blob: bytes) -> int:
    """The smallest TFLM tensor arena (a multiple of ARENA_ALIGN) the model allocates and runs in."""
    hi = 4096
    while (why := _arena_try(blob, hi)) is not None:
        if hi >= 1 << 24:  # not a size problem: an op TFLM lacks, or an unsupported type
            raise RuntimeError(why)
        hi *= 2
    lo = 0  # lo fails (or is 0), hi works: a bisection, since an arena that fits fits larger too
    while hi - lo > ARENA_ALIGN:
        mid = (lo + hi) // 2 // ARENA_ALIGN * ARENA_ALIGN
        if mid <= lo:
            break
        lo, hi = (lo, mid) if _arena_try(blob, mid) is None else (mid, hi)
    return hi


def recorded_arena(ip) -> dict[str, int]:
    """TFLM's RecordingMicroAllocator's own account of an allocated interpreter: total, head (the
    planned tensors: activations, inputs, outputs, scratch) and tail (persistent: TFLM's node and
    tensor structures, the kernels' op data such as per-channel multipliers and lookup tables)."""
    with quiet() as said:
        ip.print_allocations()
    text = "\n".join(said)
    return {k: int(m.group(1)) for k in ("total", "head", "tail")
            if (m := re.search(rf"Arena allocation {k} (\d+) bytes", text))}


def tflite_tick(stages: dict[str, Stage], b) -> np.ndarray:
    """verify's c_tick with TFLite models: every board's m0, gathered; then m1; then the action.

    The GRU state entering the tick is the float rollout's (b.h); the messages are the quantized
    models' own (dequantized from the sender's integers; the receiver quantizes them again)."""
    size = b.size
    node = b.node.numpy()
    m0 = np.stack([stages["a"](node[i:i + 1])[0][0] for i in range(size)]).astype(np.float32)
    ins = board_inputs(b, m0, m0)["b"]
    m1 = np.stack([stages["b"](*[a[i] for a in ins])[0][0] for i in range(size)]).astype(np.float32)
    ins = board_inputs(b, m0, m1)["c"]
    return np.stack([stages["c"](*[a[i] for a in ins])[0][0] for i in range(size)])


def _dist(err: np.ndarray) -> dict[str, float]:
    e = np.abs(err).reshape(-1)
    return {"max": float(e.max()), "mean": float(e.mean()), "p99": float(np.percentile(e, 99))}


# ---- the benchmark ------------------------------------------------------------------------------
@dataclass
class Row:
    scheme: str
    runtime: str
    error: dict[str, float]  # |action diff| vs torch float: max, mean, p99
    model_bytes: int | None  # .tflite flatbuffers, three stages (swarmform: None)
    const_bytes: int  # constant data: weights, biases (swarmform: its const arrays, weight_bytes)
    ram_bytes: int | None  # TFLM: the three smallest arenas; swarmform: working RAM per tick
    tensor_bytes: int | None  # of that, tensors (TFLM: the arenas' planned head; swarmform: all of it)
    float_ops: list[str] = field(default_factory=list)
    stages: dict = field(default_factory=dict)
    seconds: float = 0.0
    note: str = ""  # why a stage ran in tf.lite rather than TFLM


def float_check(w, k, batches, refs) -> dict[str, float]:
    """Float TFLite (both ELU forms) vs torch, stage by stage on torch's own inputs (verify's
    onnxruntime check), over the parity inputs: max |diff| of m0, m1, action and h'."""
    worst: dict[str, float] = {}
    for elu in ("int", "float"):
        g = Graphs(w, k, elu)
        stages = {st: Stage(convert(g, st, None, None)) for st in "abc"}
        for b, r in zip(batches, refs, strict=True):
            ins = board_inputs(b, r.m0.numpy(), r.m1.numpy())
            got = {"m0": [stages["a"](x)[0][0] for x in ins["a"][0]],
                   "m1": [stages["b"](*[a[i] for a in ins["b"]])[0][0] for i in range(b.size)]}
            outs = [stages["c"](*[a[i] for a in ins["c"]]) for i in range(b.size)]
            got["action"] = [o[0][0] for o in outs]
            got["h"] = [o[1][0] for o in outs]
            want = {"m0": r.m0, "m1": r.m1, "action": r.action, "h": r.h_out}
            for key, vals in got.items():
                d = float(np.abs(np.stack(vals) - want[key].numpy()).max())
                worst[f"{elu} ELU {key}"] = max(worst.get(f"{elu} ELU {key}", 0.0), d)
    return worst


def run(model: str, calib: int, cap: int, log=print) -> dict:
    t_all = time.perf_counter()
    actor, meta = load_model(model)
    actor.eval()
    n = int(meta["n_train"])
    templates = resolve("all", n)
    horizon = horizon_for(n)
    w = float_weights(actor)
    rng = np.random.default_rng(0)

    # held-out inputs, exactly verify's
    batches = list(rollouts(actor, n, templates, PARITY_EPISODES, PARITY_SEED_BASE, horizon,
                            every=PARITY_EVERY))
    refs = [reference_step(actor, b) for b in batches]
    want = np.concatenate([r.action.numpy() for r in refs])
    k = batches[0].mask.shape[1]
    boards = sum(b.size for b in batches)
    log(f"model {model} ({meta['hash'][:16]}), N = {n}: {len(batches)} ticks, {boards} held-out board-ticks "
        f"(seeds {PARITY_SEED_BASE}.., every {PARITY_EVERY}th tick), K = {k}")

    rows: list[Row] = []
    # swarmform: the Python integer reference, bit-exact with the C, through verify's ref_tick
    t0 = time.perf_counter()
    with quiet():  # calibrate's progress bar
        ranges = calibrate(actor, n, templates, calib, horizon)

    def swarmform_error(qm) -> dict[str, float]:
        ref = reference_for(qm)
        got = [ref_tick(ref, qm.fracs, b, ref.quantize_state(b.h.numpy()))[0] / 2.0 ** qm.fracs["state"]
               for b in batches]
        return _dist(np.concatenate(got) - want)

    qm = quantize(actor, "int8", ranges)
    ram = footprint.working_ram(actor.hidden, "int8")
    rows.append(Row("swarmform int8", "int ref (= C)", swarmform_error(qm), None, qm.weight_bytes, ram, ram,
                    seconds=time.perf_counter() - t0))
    # the same integer pipeline with int8 stored activations (bench/export.py's width table): no
    # shipped scheme, so footprint.py has no RAM figure for it, but the like-for-like partner of
    # TFLite's int8 rows
    try:
        qm8 = quantize(actor, "int8", ranges, abits=8)
    except ScaleOverflowError as exc:
        log(f"swarmform with int8 activations does not fit: {exc}")
    else:
        rows.append(Row("swarmform a8 (ref)", "int ref only", swarmform_error(qm8), None, qm8.weight_bytes,
                        None, None))

    # float TFLite vs torch: the rebuilt graphs are the actor before anything is quantized
    t0 = time.perf_counter()
    check = float_check(w, k, batches, refs)
    log("float TFLite vs torch, stage by stage on torch's inputs, max |diff|: "
        + ", ".join(f"{key} {v:.1e}" for key, v in check.items()) + f" ({time.perf_counter() - t0:.1f} s)")
    worst = max(check.values())
    if worst > FLOAT_BOUND:  # the quantized rows would measure some other network
        raise SystemExit(f"bench/tflm.py: the float TFLite graphs differ from torch by {worst:.2g} "
                         f"(> {FLOAT_BOUND:g}): the rebuilt stages are not the actor")

    t0 = time.perf_counter()
    rep = calibration_set(actor, n, templates, calib, cap, rng)
    log(f"representative data: {rep['a'][0].shape[0]} board-ticks per stage from {calib} calibration "
        f"episodes (seeds {CALIB_SEED_BASE}.., every tick; the same rollouts swarmform calibrates on), "
        f"{time.perf_counter() - t0:.1f} s")

    variants = {"tflm float32": (None, "int"), **SCHEMES}
    for name, (act, elu) in variants.items():
        t0 = time.perf_counter()
        g = Graphs(w, k, elu)
        blobs = {st: convert(g, st, act, rep[st]) for st in "abc"}
        stages = {st: Stage(bl) for st, bl in blobs.items()}
        facts = {st: model_facts(bl) for st, bl in blobs.items()}
        err = np.concatenate([tflite_tick(stages, b) for b in batches]) - want
        fell = [st for st, s in stages.items() if s.runtime != "tflm"]
        runtime = "tflm" if not fell else f"tf.lite ({','.join(fell)})"
        note = "; ".join(f"stage {st} in tf.lite, TFLM said: {stages[st].why}" for st in fell)
        rows.append(Row(name, runtime, _dist(err), sum(len(bl) for bl in blobs.values()),
                        sum(f["const_bytes"] for f in facts.values()),
                        None if fell else sum(s.arena for s in stages.values()),
                        None if fell else sum(s.recorded.get("head", 0) for s in stages.values()),
                        sorted({o for f in facts.values() for o in f["float_ops"]}) if act else ["all"],
                        {st: {"tflite_bytes": len(blobs[st]), "arena_bytes": stages[st].arena,
                              "arena_recorded": stages[st].recorded, "runtime": stages[st].runtime,
                              **facts[st]} for st in "abc"},
                        time.perf_counter() - t0, note))
        log(f"  {name}: converted, arenas sized and run in {rows[-1].seconds:.1f} s")

    return {"model": str(model), "model_hash": meta["hash"], "n": n, "k": k, "board_ticks": boards,
            "parity": {"episodes": PARITY_EPISODES, "seed_base": PARITY_SEED_BASE, "every": PARITY_EVERY},
            "calibration": {"episodes": calib, "seed_base": CALIB_SEED_BASE, "horizon": horizon,
                            "representative_board_ticks": int(rep["a"][0].shape[0])},
            "mask_offset": MASK_OFFSET, "float_check": check,
            "versions": {"tensorflow": tf.__version__, "tflite_micro": _version("tflite-micro"),
                         "torch": torch.__version__},
            "rows": [r.__dict__ for r in rows], "seconds": time.perf_counter() - t_all}


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "?"


def table(doc: dict) -> str:
    out = [f"action |diff| vs torch float over {doc['board_ticks']} held-out board-ticks x 2 "
           f"(N = {doc['n']}); bytes summed over the three stages",
           f"{'scheme':<21}{'max':>9}{'mean':>9}{'p99':>9}{'.tflite B':>10}{'const B':>8}{'RAM B':>7}"
           f"{'tensors B':>10}  {'runs in':<17}float ops"]
    for r in doc["rows"]:
        e = r["error"]
        model_b, ram, tens = ("-" if r[key] is None else str(r[key]) for key in ("model_bytes", "ram_bytes",
                                                                                   "tensor_bytes"))
        out.append(f"{r['scheme']:<21}{e['max']:>9.2e}{e['mean']:>9.2e}{e['p99']:>9.2e}{model_b:>10}"
                   f"{r['const_bytes']:>8}{ram:>7}{tens:>10}  {r['runtime']:<17}"
                   f"{', '.join(r['float_ops']) or 'none'}")
    out += [f"{r['scheme']}: {r['note']}" for r in doc["rows"] if r.get("note")]
    v = doc["versions"]
    out += ["RAM B: TFLM, the smallest arena each stage allocates and runs in, summed (three",
            "  interpreters); swarmform, export/footprint.py's working RAM per tick (static RAM 0).",
            "tensors B: TFLM, the arenas' planned tensors (the rest is TFLM's own structures and op",
            "  data); swarmform, all of its RAM.  a8: the same integer pipeline, int8 activations.",
            f"tensorflow {v['tensorflow']}, tflite-micro {v['tflite_micro']}, torch {v['torch']}; "
            f"mask offset {doc['mask_offset']:g}; {doc['seconds']:.0f} s"]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(Path(__file__).resolve().parent.parent / "models" / "n10.pt"))
    ap.add_argument("--json", help="also write the results here as JSON")
    ap.add_argument("--calib", type=int, default=8, help="calibration episodes, both schemes (default 8)")
    ap.add_argument("--rep-cap", type=int, default=4096,
                    help="most calibration board-ticks fed to TFLite's calibrator, drawn at random (default "
                         "4096; on n10 all 24,000 gave the same errors to within 1%%)")
    args = ap.parse_args(argv)
    need()
    torch.set_num_threads(1)
    doc = run(args.model, args.calib, args.rep_cap)
    print(table(doc))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
