"""Where compiled C is cached, and the one compile that fills the cache.

Every C build of the project goes through `compile_cached`: the world's kernels (hil_sim/native),
the host policy and the ports (toolchain/host.py), the benches.  Its output is
build_root()/<key>/<name>, where the key hashes the compiler, its flags and the bytes of every
source, header and extra input (a linker script), so an unchanged build is reused and a changed
one can never be.  The compiler writes into a temporary folder beside the output and os.replace
moves the result in, so a process building in parallel sees no file or the whole one.

It lives on the ground floor because hil_sim may import no room but spec (tests/test_rooms.py).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import subprocess
import tempfile
from pathlib import Path

from swarmform.spec.errors import InputError

CHECKOUT = Path(__file__).resolve().parent.parent  # a checkout's root; in a wheel, the package
COMPILE_TIMEOUT_S = 300  # a compile that hangs (a stuck cross compiler, a full disk) fails, not waits
BUILD_ERROR_LINES = 6  # of the compiler's stderr, in a BuildFailed message


class BuildFailed(InputError):
    """The compiler refused a build (a generated file edited or cut short, a header missing), or
    ran past its time: the message has the compiler's first lines; the whole output is in the
    build folder's log."""


def build_root() -> Path:
    """Where compiled builds are cached: SWARMFORM_BUILD_DIR, else build/host in a writable checkout
    (spec/ sits beside pyproject.toml; build/ is git-ignored), else the user's cache folder
    ($XDG_CACHE_HOME or ~/.cache, then swarmform/build): an installed package never writes into
    site-packages."""
    if os.environ.get("SWARMFORM_BUILD_DIR"):
        return Path(os.environ["SWARMFORM_BUILD_DIR"])
    if (CHECKOUT / "pyproject.toml").is_file() and os.access(CHECKOUT, os.W_OK):
        return CHECKOUT / "build" / "host"
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "swarmform" / "build"


def build_key(cc: str, flags: list[str], sources: list[Path], include_dirs: list[Path],
              link: tuple[str, ...] = (), inputs: tuple[Path, ...] = ()) -> str:
    """16 hex digits of the hash of the command and the bytes of every file the build may read."""
    h = hashlib.sha256(" ".join([cc, *flags, *link]).encode())
    for path in sorted({*sources, *inputs, *(p for d in include_dirs for p in d.rglob("*.h"))}):
        h.update(str(path.name).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def compile_cached(cc: str, flags: list[str], sources: list[Path], include_dirs: list[Path], name: str,
                   link: tuple[str, ...] = (), inputs: tuple[Path, ...] = (),
                   timeout: float = COMPILE_TIMEOUT_S) -> Path:
    """cc flags -I.. sources -o build_root()/<key>/name link, reused when its key is unchanged.

    Raises BuildFailed when the compiler fails or runs past `timeout` seconds, and OSError when
    `cc` cannot be run at all."""
    out = build_root() / build_key(cc, flags, sources, include_dirs, link, inputs) / name
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    log = out.parent / f"{name}.log"
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        tmp_out = Path(tmp) / out.name
        cmd = [cc, *flags, *(f"-I{d}" for d in include_dirs), *map(str, sources), "-o", str(tmp_out),
               *link]
        returncode, stderr = _run(cmd, timeout)
        if returncode is None:
            raise build_failed(cmd, f"error: still compiling after {timeout:g} s, stopped\n{stderr}", log)
        if returncode != 0:
            raise build_failed(cmd, stderr, log)
        os.replace(tmp_out, out)  # atomic: a parallel build sees no file or the whole one
    return out


def _run(cmd: list[str], timeout: float) -> tuple[int | None, str]:
    """(exit status, stderr); status None when it ran past `timeout` and was killed, with the
    processes it started (cc1, as, ld: they would hold the pipes open past a kill of the driver)."""
    with subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          start_new_session=True) as proc:
        try:
            stderr = proc.communicate(timeout=timeout)[1]
        except subprocess.TimeoutExpired:
            _kill_group(proc.pid)
            return None, proc.communicate()[1]
        except BaseException:  # Ctrl-C: in a session of its own, the compiler would not see it
            _kill_group(proc.pid)
            raise
        return proc.returncode, stderr


def _kill_group(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pid, signal.SIGKILL)


def build_failed(cmd: list[str], stderr: str, log: Path) -> BuildFailed:
    """The compiler's first lines (errors first: they name the file at fault), the rest in `log`."""
    log.write_text(" ".join(cmd) + "\n" + stderr)
    lines = stderr.strip().splitlines()
    first = [ln for ln in lines if "error" in ln][:BUILD_ERROR_LINES] or lines[:BUILD_ERROR_LINES]
    more = f"\n  ({len(lines) - len(first)} more lines in {log})" if len(lines) > len(first) else ""
    return BuildFailed(f"{Path(cmd[0]).name} failed to build {log.stem}:\n  " + "\n  ".join(first) + more)
