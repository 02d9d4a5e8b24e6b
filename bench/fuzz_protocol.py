"""Fuzz the frame decoder and the board state machine under AddressSanitizer + UBSan.

Builds firmware/core (protocol, board, obs, policy, nn) with an exported model and
bench/fuzz_protocol.c into a host program with -fsanitize=address,undefined (any finding
aborts), then feeds it valid, mutated and random frames (see the .c file for the mix).  Prints
one JSON line: inputs, frames decoded, ERROR frames sent, ignored messages, completed ticks,
and how many inputs ended in each phase.

    python bench/fuzz_protocol.py [--inputs 1000000] [--seed 0] [--scheme f32|w8a32|int8] [--policy DIR]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from swarmform.models import DIR as MODELS
from swarmform.spec.build_cache import build_root
from swarmform.spec.limits import SCHEMES
from swarmform.toolchain.host import BOARD_CORE, CORE, STRICT, gcc, nn_sources

REPO = Path(__file__).resolve().parent.parent
_BENCH = Path(__file__).resolve().parent

SANITIZE = ["-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
            "-fno-omit-frame-pointer"]


def build(policy_dir: Path) -> Path:
    """The sanitized fuzz program for one export (cached by the bytes of every input)."""
    cc = gcc()
    src = [*(CORE / f for f in BOARD_CORE), *nn_sources(), policy_dir / "policy_model.c",
           Path(__file__).with_suffix(".c")]
    h = hashlib.sha256(" ".join([cc, *STRICT, *SANITIZE]).encode())
    for p in [*src, *CORE.glob("*.h"), policy_dir / "policy_model.h"]:
        h.update(p.read_bytes())
    out = build_root().parent / "fuzz" / h.hexdigest()[:16] / "fuzz_protocol"
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        cmd = [cc, *STRICT, *SANITIZE, f"-I{CORE}", f"-I{policy_dir}", *map(str, src), "-o", str(out), "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"fuzz build failed:\n{' '.join(cmd)}\n{res.stderr}")
    return out


def run(policy_dir: Path, inputs: int, seed: int = 0) -> dict:
    """Run the fuzzer; raises with the sanitizer's report on any finding."""
    exe = build(Path(policy_dir))
    env = {**os.environ, "ASAN_OPTIONS": "abort_on_error=1:detect_leaks=0",
           "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"}
    t0 = time.perf_counter()
    res = subprocess.run([str(exe), str(inputs), str(seed)], capture_output=True, text=True, env=env)
    if res.returncode != 0 or res.stderr.strip():
        raise RuntimeError(f"fuzz run failed (exit {res.returncode}, seed {seed}):\n{res.stderr[-4000:]}")
    out = json.loads(res.stdout)
    out.update(seed=seed, seconds=round(time.perf_counter() - t0, 2))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scheme", default="f32", choices=list(SCHEMES))
    ap.add_argument("--policy", default=None, help="an export folder (default: export models/n10.pt)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        policy = Path(args.policy) if args.policy else Path(tmp) / args.scheme
        if not args.policy:
            from swarmform.export.commands import export

            export(MODELS / "n10.pt", args.scheme, policy, "host", 1, False)
        print(json.dumps({"scheme": args.scheme, **run(policy, args.inputs, args.seed)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
