"""The world's compiled kernels: C loops the batched torch world calls where a compiler is at hand.

Each kernel is the plain loop of its BENCHMARK.md definition, built once with the system C compiler
(`cc`, or $CC) into a cache folder keyed by the source's hash, and loaded with ctypes.  Where no
compiler is found, or SWARMFORM_KERNELS=torch, `load()` returns None and the world uses its torch
form, which the tests hold to the same bits.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCES = ("push_apart.c", "sense.c")
FLAGS = ["-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-std=c99"]
_LIB: ctypes.CDLL | None | bool = False  # False: not tried yet


def cache_dir() -> Path:
    root = os.environ.get("SWARMFORM_BUILD_DIR")
    if root:
        return Path(root) / "kernels"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "swarmform" / "kernels"


def _build(cc: str) -> Path:
    src = [HERE / s for s in SOURCES]
    key = hashlib.sha256(b"".join(p.read_bytes() for p in src) + " ".join([cc, *FLAGS]).encode())
    out = cache_dir() / f"world_kernels-{key.hexdigest()[:16]}.so"
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    os.close(fd)
    try:
        res = subprocess.run([cc, *FLAGS, "-o", tmp, *map(str, src), "-lm"], capture_output=True, text=True,
                             timeout=300)
        if res.returncode != 0:
            raise OSError(f"{cc} failed on {', '.join(SOURCES)}:\n{res.stderr.strip()}")
        os.replace(tmp, out)  # atomic: a parallel process sees the old state or the whole library
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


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
    except (OSError, subprocess.SubprocessError) as exc:
        print(f"swarmform: the world's C kernels did not build, using torch ({exc})", file=sys.stderr)
        return None
    lib.swarmform_push_apart.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, ctypes.c_double]
    lib.swarmform_push_apart.restype = None
    lib.swarmform_sense.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int64, ctypes.c_int64, ctypes.c_double] \
        + [ctypes.c_void_p] * 4
    lib.swarmform_sense.restype = None
    _LIB = lib
    return lib
