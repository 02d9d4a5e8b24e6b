"""bench/runtime.py --quick: the real runtime (router, world, boards in workers) prints its tables."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
NUM = r"[0-9]+(?:\.[0-9]+)?"


def test_quick_run_prints_every_table(n10_export):
    export = n10_export("f32")
    cmd = [sys.executable, str(REPO / "bench" / "runtime.py"), "--quick", "--export", str(export)]
    from tools import HANG_GUARD_S

    # a hang guard, not a speed check: 21 s alone, 55+ s under load (it once failed at a fixed 55 s)
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    # lockstep: N, Zenoh ticks/s, local ticks/s, ratio, deliveries/tick, world puts/tick, world and
    # workers CPU ms/tick, CPU us/delivery, join s, handshake s
    assert re.search(r"^\| 4 \|" + rf" {NUM} \|" * 10 + "$", out, re.M), out
    # realtime: N, misses, miss rate %, ticks/s, deliveries/tick, world puts/tick, world and workers
    # CPU ms/tick, world and workers CPU us/delivery
    assert re.search(rf"^\| 4 \| [0-9]+ \| {NUM} % \|" + rf" {NUM} \|" * 7 + "$", out, re.M), out
    assert re.search(r"^largest N under 1 % misses at 10 Hz: [0-9]+", out, re.M), out
    # latency: N, mode, deliveries, p50, p99, max
    m = re.search(rf"^\| 4 \| lockstep \| ([0-9]+) \| ({NUM}) \| ({NUM}) \| {NUM} \|$", out, re.M)
    assert m, out
    assert int(m.group(1)) > 0 and 0 < float(m.group(2)) <= float(m.group(3))
