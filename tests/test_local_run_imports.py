"""The in-process lockstep reference (runtime/local.py) runs without Zenoh: neither it nor anything it
imports loads zenoh, so the reference the distributed run is held to needs no transport at all.
Checked in a fresh interpreter, where nothing else (a test, a fixture) has loaded zenoh first."""

from __future__ import annotations

import subprocess
import sys

from tools import HANG_GUARD_S

# The in-process run and the Zenoh-free pieces the world shares with it (runtime/world.py's split).
ZENOH_FREE = ("swarmform.runtime.local", "swarmform.runtime.radio_relay", "swarmform.runtime.wire_packing",
              "swarmform.runtime.events")


def test_the_in_process_run_does_not_load_zenoh():
    code = ("import importlib, sys\n"
            f"for m in {ZENOH_FREE!r}:\n"
            "    importlib.import_module(m)\n"
            "    assert 'zenoh' not in sys.modules, m + ' loads zenoh'\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert r.returncode == 0, r.stderr
