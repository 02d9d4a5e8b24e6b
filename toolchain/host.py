"""Build firmware/core for the host with gcc and call it through ctypes.

The policy library (firmware/core/policy.c + nn/*.c + a generated policy_model.c +
toolchain/host_batch.c) for verify and the closed loop, and the ports (firmware/ports/host as a program,
firmware/ports/qemu as an mps2-an385 image).  Every build goes through the one build cache,
spec/build_cache.py (build/host/ in a checkout, the user's cache for an installed package,
SWARMFORM_BUILD_DIR overrides; keyed by the flags and the bytes of every source and header).
"""

from __future__ import annotations

import ctypes
import os
import shutil
from pathlib import Path

import numpy as np

from swarmform.firmware import CORE, PORTS
from swarmform.spec.build_cache import compile_cached
from swarmform.spec.errors import InputError

HERE = Path(__file__).resolve().parent
# -ffp-contract=off: no fused multiply-add, so float code gives the same bits on every target (obs.c)
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off"]
CFLAGS = [*STRICT, "-O2", "-fPIC"]


class ToolchainMissing(InputError):
    """No host C compiler: verify and the C tests need gcc."""


def gcc() -> str:
    path = shutil.which(os.environ.get("CC", "gcc"))
    if path is None:
        raise ToolchainMissing("gcc not found on PATH: building firmware/core for the host needs a C "
                               "compiler (apt-get install gcc)")
    return path


def nn_sources() -> list[Path]:
    return sorted((CORE / "nn").glob("*.c"))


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


# ---- the int8 weight layout ----------------------------------------------------------------------
# The int8 scheme's packed matrices (firmware/core/nn/nn.h).  Defined in the toolchain, under the
# C it feeds: export/codegen.py packs policy_model.c with it (the toolchain may not import export/),
# and the per-op tests' NNLib (tests/nn_ops.py) packs the reference's matrices.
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


# ---- the ports (firmware/ports/): whole programs over the board core ---------------------------
BOARD_CORE = ("board.c", "obs.c", "placement.c", "shape.c", "handshake.c", "safety.c", "protocol.c", "cobs.c",
              "crc16.c", "policy_io.c", "policy.c")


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
