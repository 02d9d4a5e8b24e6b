"""The world's compiled kernels: C loops the batched torch world calls where a compiler is at hand.

Each kernel is the plain loop of its BENCHMARK.md definition, built once with the system C compiler
($CC, else `cc`, else `gcc`) into the project's one build cache (spec/build_cache.py: keyed by the
compiler, the flags and the sources' bytes), and loaded with ctypes.  Where no compiler is found,
or SWARMFORM_KERNELS=torch, `load()` returns None and the world uses its torch form, which the
tests hold to the same bits.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import sys
from pathlib import Path

from swarmform.spec.build_cache import BuildFailed, compile_cached

HERE = Path(__file__).resolve().parent
SOURCES = ("push_apart.c", "sense.c")
# -ffp-contract=off -fno-fast-math: no fused multiply-add, no reassociation: the loops' IEEE order,
# which tests/test_kernels.py holds to the bit against a plain Python loop
FLAGS = ["-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-std=c99"]
_LIB: ctypes.CDLL | None | bool = False  # False: not tried yet


def _build(cc: str) -> Path:
    return compile_cached(cc, FLAGS, [HERE / s for s in SOURCES], [], "libworld_kernels.so", ("-lm",))


def load() -> ctypes.CDLL | None:
    """The kernels' library, built on first use; None where the torch forms must serve."""
    global _LIB
    if _LIB is not False:
        return _LIB
    _LIB = None
    if os.environ.get("SWARMFORM_KERNELS", "") == "torch":
        return None
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    try:
        lib = ctypes.CDLL(str(_build(cc)))
    except (OSError, BuildFailed) as exc:
        print(f"swarmform: the world's C kernels did not build, using torch ({exc})", file=sys.stderr)
        return None
    lib.swarmform_push_apart.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, ctypes.c_double]
    lib.swarmform_push_apart.restype = None
    lib.swarmform_sense.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int64, ctypes.c_int64, ctypes.c_double] \
        + [ctypes.c_void_p] * 4
    lib.swarmform_sense.restype = None
    _LIB = lib
    return lib
