"""Build firmware/core for the host with gcc and call it through ctypes.

Two libraries: the policy (firmware/core/policy.c + nn/*.c + a generated policy_model.c +
toolchain/host_batch.c) for verify and the closed loop, and the bare ops (nn/*.c +
toolchain/host_ops.c) for the per-layer tests; and the ports (firmware/ports/host as a program,
firmware/ports/qemu as an mps2-an385 image).  Builds go to a cache folder (build_root: build/host/
in a checkout, git-ignored; ~/.cache/swarmform/build for an installed package; SWARMFORM_BUILD_DIR
overrides), keyed by the compiler flags and the bytes of every source and header, so an unchanged
build is reused and a changed one can never be.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from swarmform.firmware import CORE, PORTS, ROOT
from swarmform.hil_sim.errors import InputError

HERE = Path(__file__).resolve().parent
# -ffp-contract=off: no fused multiply-add, so float code gives the same bits on every target (obs.c)
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off"]
CFLAGS = [*STRICT, "-O2", "-fPIC"]


class ToolchainMissing(InputError):
    """No host C compiler: verify and the C tests need gcc."""


class BuildFailed(InputError):
    """gcc refused a build (a generated file edited or cut short, a header missing): the message
    has the compiler's first lines; the whole output is in the build folder's log."""


BUILD_ERROR_LINES = 6  # of the compiler's stderr, in a BuildFailed message


def gcc() -> str:
    path = shutil.which(os.environ.get("CC", "gcc"))
    if path is None:
        raise ToolchainMissing("gcc not found on PATH: building firmware/core for the host needs a C "
                               "compiler (apt-get install gcc)")
    return path


def nn_sources() -> list[Path]:
    return sorted((CORE / "nn").glob("*.c"))


def build_root() -> Path:
    """Where compiled builds are cached: SWARMFORM_BUILD_DIR, else build/host in a checkout (the
    firmware folder sits beside pyproject.toml), else the user's cache folder."""
    if os.environ.get("SWARMFORM_BUILD_DIR"):
        return Path(os.environ["SWARMFORM_BUILD_DIR"])
    checkout = ROOT.parent
    if (checkout / "pyproject.toml").is_file() and os.access(checkout, os.W_OK):
        return checkout / "build" / "host"
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "swarmform" / "build"


def compile_cached(cc: str, flags: list[str], sources: list[Path], include_dirs: list[Path], name: str,
                   link: tuple[str, ...] = (), inputs: tuple[Path, ...] = ()) -> Path:
    """cc flags -I.. sources -o build_root()/<key>/name link, keyed by the compiler, the flags and
    the bytes of every source, header and extra input (a linker script); reused when unchanged."""
    h = hashlib.sha256(" ".join([cc, *flags, *link]).encode())
    for path in sorted({*sources, *inputs, *(p for d in include_dirs for p in d.rglob("*.h"))}):
        h.update(str(path.name).encode())
        h.update(path.read_bytes())
    out = build_root() / h.hexdigest()[:16] / name
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        tmp_out = Path(tmp) / out.name
        cmd = [cc, *flags, *(f"-I{d}" for d in include_dirs), *map(str, sources), "-o", str(tmp_out),
               *link]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise build_failed(cmd, res.stderr, out.parent / f"{name}.log")
        os.replace(tmp_out, out)
    return out


def build_failed(cmd: list[str], stderr: str, log: Path) -> BuildFailed:
    """The compiler's first lines (errors first: they name the file at fault), the rest in `log`."""
    log.write_text(" ".join(cmd) + "\n" + stderr)
    lines = stderr.strip().splitlines()
    first = [ln for ln in lines if "error" in ln][:BUILD_ERROR_LINES] or lines[:BUILD_ERROR_LINES]
    more = f"\n  ({len(lines) - len(first)} more lines in {log})" if len(lines) > len(first) else ""
    return BuildFailed(f"{Path(cmd[0]).name} failed to build {log.stem}:\n  " + "\n  ".join(first) + more)


def compile_shared(sources: list[Path], include_dirs: list[Path], name: str,
                   extra: tuple[str, ...] = ()) -> Path:
    return compile_cached(gcc(), [*CFLAGS, *extra, "-shared"], sources, include_dirs, f"lib{name}.so",
                          ("-lm",))


def _p(a: np.ndarray):
    return a.ctypes.data_as(ctypes.c_void_p)


def _c(a, dtype) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=dtype)


# ---- the policy -------------------------------------------------------------------------------
class PolicyLib:
    """The three stage entry points of one exported model, batched over b boards."""

    def __init__(self, export_dir: Path):
        export_dir = Path(export_dir)
        src = [CORE / "policy.c", *nn_sources(), export_dir / "policy_model.c", HERE / "host_batch.c"]
        self.path = compile_shared(src, [CORE, export_dir], "policy")
        lib = self.lib = ctypes.CDLL(str(self.path))
        for fn in ("host_hidden", "host_k_max", "host_work_bytes"):
            getattr(lib, fn).restype = ctypes.c_int
        lib.host_model_hash.restype = lib.host_scheme.restype = ctypes.c_char_p
        for fn in ("host_stage_a", "host_stage_b", "host_stage_c"):
            getattr(lib, fn).restype = None
        self.scheme = lib.host_scheme().decode()  # policy_model.h POLICY_SCHEME_NAME
        self.hidden, self.k_max = lib.host_hidden(), lib.host_k_max()
        self.model_hash = lib.host_model_hash().decode()
        self.work_bytes = lib.host_work_bytes()
        self.dtype = np.int16 if self.scheme == "int8" else np.float32
        self.edge_dtype = np.int32 if self.scheme == "int8" else np.float32  # policy.h policy_edge_t

    def stage_a(self, node: np.ndarray) -> np.ndarray:
        node = _c(node, self.dtype)
        m0 = np.zeros((node.shape[0], self.hidden), self.dtype)
        self.lib.host_stage_a(node.shape[0], _p(node), _p(m0))
        return m0

    def stage_b(self, m0_own, m0_nbr, edge, mask) -> np.ndarray:
        m0_own, m0_nbr, edge = _c(m0_own, self.dtype), _c(m0_nbr, self.dtype), _c(edge, self.edge_dtype)
        mask = _c(mask, np.uint8)
        m1 = np.zeros_like(m0_own)
        self.lib.host_stage_b(m0_own.shape[0], _p(m0_own), _p(m0_nbr), _p(edge), _p(mask), _p(m1))
        return m1

    def stage_c(self, m1_own, m1_nbr, edge, mask, h) -> tuple[np.ndarray, np.ndarray]:
        m1_own, m1_nbr, edge = _c(m1_own, self.dtype), _c(m1_nbr, self.dtype), _c(edge, self.edge_dtype)
        mask, h = _c(mask, np.uint8), np.array(h, dtype=self.dtype, order="C")
        act = np.zeros((m1_own.shape[0], 2), self.dtype)
        self.lib.host_stage_c(m1_own.shape[0], _p(m1_own), _p(m1_nbr), _p(edge), _p(mask), _p(h),
                              _p(act))
        return act, h


# ---- the bare ops (per-layer tests) -------------------------------------------------------------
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


# The int8 scheme's packed matrices (firmware/core/nn/nn.h).  Defined here, beside NNLib whose
# wrappers pack the reference's matrices, and used by export/codegen.py for policy_model.c (the
# toolchain may not import export/).
PACK_ROWS = 8  # nn_fixed.h NN_PACK_ROWS: the rows one pass of the int8 kernel computes


def pack_int8(w: np.ndarray, blocks: int = 1) -> np.ndarray:
    """An int8 [out][in] matrix as the int8 kernels read it (nn.h "packed"), as uint32 words: each
    of `blocks` equal blocks of rows split into groups of PACK_ROWS rows (the last group of a
    block holds the rest), each group written column by column, a column as ceil(rows / 4)
    words holding four rows each (row 4k + b in bits 8b..8b+7 of word k), every weight as the
    byte w + 128; the bytes of a last word's missing rows are 128 (weight 0).  The C recovers
    w exactly (nn_fixed.h); the words make every group 4-byte aligned for the M0+'s LDR."""
    w = np.asarray(w)
    if w.dtype != np.int8 or w.ndim != 2 or w.shape[0] % blocks:
        raise ValueError(f"pack_int8: an int8 matrix of {blocks} equal row blocks, not {w.dtype} "
                         f"{w.shape}")
    rows = w.shape[0] // blocks
    words = []
    for b in range(0, w.shape[0], rows):
        for g in range(b, b + rows, PACK_ROWS):
            grp = w[g:min(g + PACK_ROWS, b + rows)].astype(np.int64) + 128  # [rows][in]
            pad = -len(grp) % 4
            grp = np.concatenate([grp, np.full((pad, w.shape[1]), 128, np.int64)])
            quads = grp.reshape(-1, 4, w.shape[1])  # [word][byte][in]
            col = (quads << (8 * np.arange(4))[None, :, None]).sum(1)  # [word][in]
            words.append(col.T.reshape(-1))  # column by column
    return np.concatenate(words).astype(np.uint32)


class NNLib:
    """firmware/core/nn built alone; each method runs one op on one board's inputs."""

    def __init__(self):
        path = compile_shared([*nn_sources(), HERE / "host_ops.c"], [CORE], "nn")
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
        fn(ctypes.byref(params), _p(m_own), _p(m_nbr), _p(edge), _p(mask), k, _p(h), _p(ebar), _p(score))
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


# ---- the ports (firmware/ports/): whole programs over the board core ---------------------------
BOARD_CORE = ("board.c", "obs.c", "frame.c", "shape.c", "safety.c", "protocol.c", "cobs.c", "crc16.c",
              "policy_io.c", "policy.c")


def board_sources(export_dir: Path) -> list[Path]:
    """The board core, the policy of one export and the shared port loop."""
    return [*(CORE / n for n in BOARD_CORE), *nn_sources(), Path(export_dir) / "policy_model.c",
            PORTS / "common" / "port_loop.c"]


def build_host_port(export_dir: Path) -> Path:
    """firmware/ports/host as a program (what its Makefile builds)."""
    export_dir = Path(export_dir)
    return compile_cached(gcc(), [*STRICT, "-O2"], [PORTS / "host" / "main.c", *board_sources(export_dir)],
                          [CORE, PORTS / "common", export_dir], "swarmform-board", ("-lm",))


QEMU_FLAGS = ["-mcpu=cortex-m3", "-mthumb", "-mfloat-abi=soft", "-O2", "-ffunction-sections",
              "-fdata-sections", *STRICT]


def build_qemu_port(export_dir: Path, cc: str = "arm-none-eabi-gcc") -> Path:
    """firmware/ports/qemu as an ELF image for qemu-system-arm -M mps2-an385."""
    export_dir, q = Path(export_dir), PORTS / "qemu"
    ld = q / "mps2_an385.ld"
    src = [q / "main.c", q / "startup.c", q / "uart.c", *board_sources(export_dir)]
    return compile_cached(cc, QEMU_FLAGS, src, [CORE, PORTS / "common", q, export_dir], "image.elf",
                          ("-nostartfiles", "--specs=nano.specs", f"-T{ld}", "-Wl,--gc-sections",
                           "-lm", "-lc", "-lgcc"), (ld,))
