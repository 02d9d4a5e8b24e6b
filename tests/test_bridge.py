"""The serial bridge (runtime/bridge.py): boards on a serial line joined to a Zenoh run.

1. The host firmware alone on a pty behind SerialEngine: its HELLO is read, EPISODE + SENSE give
   its layer-0 NEIGHBOUR_MSG back through the attach callback; a missing port is an InputError
   naming it, and `swarmform bridge` on one exits 2 with the port in the message.
2. The mixed team of issue 6: a lockstep N = 10 episode on `swarmform run`'s machinery
   (runtime.run.run) with boards 0..7 native engines in worker processes, board 8 the host firmware
   program on a pty and board 9 the mps2-an385 image under QEMU (`-serial pty`), both joined through
   SerialEngine + runtime.board.serve (what `swarmform bridge` runs).  Its final positions must
   equal the all-emulated team's (runtime.local.run_local with 10 native engines): exactly for int8,
   within F32_POS_BOUND for f32 (QEMU runs soft-float Cortex-M3 code, see below).

The host firmware reads and writes the pty's master side as its stdin/stdout; SerialEngine opens
the slave path with pyserial, as it would /dev/ttyACM0.  pyserial's open flushes the input
buffer, so the firmware starts only after the port is open (QEMU: paused with -S until then).
Every wait is bounded; processes are killed in finally; Zenoh listens on loopback only.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import time
import tty

import numpy as np
import pytest
from port_link import run_with_outside_boards, stop_processes
from tools import HANG_GUARD_S

from swarmform.hil_sim.benchmark import EVAL_SEED_BASE
from swarmform.hil_sim.server import EpisodeServer, RadioConfig
from swarmform.hil_sim.templates import builtin
from swarmform.runtime.bridge import SerialEngine, SerialPortError
from swarmform.spec import protocol as P

N = 10
SHAPE = "circular"
# The benchmark horizon for N <= 10 is 300 ticks; the QEMU board's UART moves ~a byte per poll
# (0.1-0.35 s a tick), so the default is the first 80 ticks.  SWARMFORM_BRIDGE_EPISODE_TICKS=300
# runs the whole episode.
TICKS = int(os.environ.get("SWARMFORM_BRIDGE_EPISODE_TICKS", "80"))
LAYER_MS = 5000  # the QEMU image's fixed layer timeout (firmware/ports/qemu/main.c); the run's default
# f32: the QEMU board's actions differ from the host build's by up to ~1.6e-6 (soft-float libm on
# the M3 vs glibc; test_qemu_episode.py), and the closed loop feeds that back and grows it.  Max
# |final position difference| to the all-emulated team, measured (circular, seed EVAL_SEED_BASE):
# 80 ticks 4.7e-8 m, 100 ticks 1.7e-7 m, 200 ticks 4.9e-5 m, 300 ticks 6.6e-4 m (contract v2's n10);
# contract v3's n10, whose boards also run the placement: 2.6e-6 m at this test's TICKS.  The bound is
# about 10x the measurement at the longest horizon of each band.  int8 is integer-only: exact.
F32_POS_BOUND = 3e-5 if TICKS <= 100 else 5e-4 if TICKS <= 200 else 5e-3


@pytest.fixture(scope="module")
def serial_mod():
    return pytest.importorskip("serial")


@pytest.fixture(scope="module")
def host_exe(n10_export):
    from tools import require

    require("gcc")
    from swarmform.toolchain.host import build_host_port

    return build_host_port(n10_export("f32"))


def host_on_pty(exe, board_id: int, procs: list) -> SerialEngine:
    """The host firmware on a pty's master side; a SerialEngine on its slave path, HELLO read."""
    master, slave = os.openpty()
    try:
        tty.setraw(slave)  # no echo of the firmware's bytes back to it before pyserial opens the port
        eng = SerialEngine(os.ttyname(slave), hello_timeout_s=0)
        procs.append(subprocess.Popen([str(exe), "--id", str(board_id), "--timeout", str(LAYER_MS)],
                                      stdin=master, stdout=master, stderr=subprocess.DEVNULL))
    finally:
        os.close(master)
        os.close(slave)  # SerialEngine holds its own fd on the slave
    if not eng.wait_hello(HANG_GUARD_S):
        eng.close()
        raise TimeoutError(f"the host firmware sent no HELLO within {HANG_GUARD_S:.0f} s")
    return eng


# ---- 1. the host firmware alone ------------------------------------------------------------------
def test_serial_engine_talks_to_the_host_firmware(serial_mod, host_exe):
    procs, eng = [], None
    try:
        eng = host_on_pty(host_exe, 0x0B0A, procs)
        name, hello = P.decode(eng.hello())
        assert name == "HELLO" and hello["board_id"] == 0x0B0A
        assert eng.backend == "serial" and eng.poll(0) == []
        got: queue.Queue = queue.Queue()
        assert eng.feed(P.encode("EPISODE", {"team_size": 3, "id": 0, "z": [0.1, 0.2, 0.3, 0.4],
                                             "q": [0.0, 0.3]}), 0) == []
        eng.feed(P.encode("SENSE", {"tick": 7, "vel_body": [0.0, 0.0], "nbr": [
            {"id": 1, "rel_pos": [0.1, 0.0], "rel_heading": 0.0},
            {"id": 2, "rel_pos": [0.0, 0.1], "rel_heading": 0.5}]}), 0)
        time.sleep(0.2)  # the answer is read before attach: it must be queued, not lost
        eng.attach(got.put)
        name, v = P.decode(got.get(timeout=HANG_GUARD_S))
        assert name == "NEIGHBOUR_MSG" and (v["tick"], v["layer"], v["sender"]) == (7, 0, 0), v
        # A frame the board refuses comes back as an ERROR, counted.
        eng.feed(P.encode("SENSE", {"tick": 8, "vel_body": [0.0, 0.0], "nbr": []}), 0)
        name, v = P.decode(got.get(timeout=HANG_GUARD_S))
        assert name == "ERROR" and v["code"] == P.ERROR_CODE["ORDER"], v
        assert eng.errors == 1
        assert got.empty()
    finally:
        if eng is not None:
            eng.close()
        stop_processes(procs)
    assert not eng._thread.is_alive()


def test_a_board_whose_hello_was_missed_is_asked_again(serial_mod, host_exe):
    procs, eng = [], None
    try:
        eng = host_on_pty(host_exe, 0x0C0C, procs)
        eng._hello = b""  # as if the port had opened after the board's start-up HELLO
        eng._hello_seen.clear()
        name, v = P.decode(eng.ask_hello(10))
        assert name == "HELLO" and v["board_id"] == 0x0C0C and eng.errors == 0
    finally:
        if eng is not None:
            eng.close()
        stop_processes(procs)


def test_a_missing_port_is_an_input_error_naming_it(serial_mod):
    with pytest.raises(SerialPortError, match="/dev/nonexistent-swarmform"):
        SerialEngine("/dev/nonexistent-swarmform", hello_timeout_s=0)


def test_bridge_command_on_a_missing_port_exits_2():
    p = subprocess.run([sys.executable, "-m", "swarmform.cli", "bridge", "--port", "/dev/nonexistent",
                        "--id", "0", "--connect", "tcp/127.0.0.1:1"],
                       capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "/dev/nonexistent" in p.stderr and "bridge" in p.stderr


# ---- 2. the mixed team ---------------------------------------------------------------------------
def qemu_on_pty(argv: list[str], qmp, procs) -> SerialEngine:
    """A QEMU board (argv: the emulator, machine and -kernel image) with its UART on a pty, held at
    reset (-S) until the engine has the pty open, joined through SerialEngine as `swarmform bridge`
    would a real board's serial port."""
    from test_qemu_episode import _qmp_cont, _read_line

    procs.append(subprocess.Popen(
        [*argv, "-nodefaults", "-display", "none", "-S", "-qmp", f"unix:{qmp},server=on,wait=off",
         "-serial", "pty"], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT))
    pts = _read_line(procs[-1].stdout.fileno(), HANG_GUARD_S, rb"char device redirected to (/dev/pts/\d+)")
    eng = SerialEngine(pts.group(1).decode(), hello_timeout_s=0)
    _qmp_cont(qmp)
    if not eng.wait_hello(HANG_GUARD_S):
        eng.close()
        raise TimeoutError(f"the QEMU board sent no HELLO within {HANG_GUARD_S:.0f} s")
    return eng


@pytest.mark.toolchain
@pytest.mark.parametrize("scheme", ["f32", "int8"])
def test_mixed_team_flies_like_the_emulated_one(scheme, serial_mod, n10_export, tmp_path):
    from tools import require

    require("gcc")
    qemu = require("qemu-system-arm")
    cc = require("arm-none-eabi-gcc")
    from swarmform.runtime.engine import open_engine
    from swarmform.runtime.local import run_local
    from swarmform.runtime.run import RunSpec, free_port
    from swarmform.toolchain.host import build_host_port, build_qemu_port

    export = n10_export(scheme)
    host, image = build_host_port(export), build_qemu_port(export, cc)
    template = builtin(SHAPE, N)

    # The reference: the all-emulated team in one process.
    server = EpisodeServer(template, EVAL_SEED_BASE, 0, TICKS, noise=None, radio=RadioConfig())
    ref, ref_stats = run_local(server, [open_engine("native", export, i, LAYER_MS) for i in range(N)],
                               layer_timeout_ms=LAYER_MS)

    port = free_port()
    spec = RunSpec(n=N, templates=[template], model=export, backend="native", external=(8, 9),
                   listen=f"tcp/127.0.0.1:{port}", horizon=TICKS, run=f"bridge-{scheme}", status=False,
                   join_timeout_s=HANG_GUARD_S, layer_timeout_ms=LAYER_MS)
    procs, engines = [], []
    budget = HANG_GUARD_S + TICKS * 2.0  # a hang guard: QEMU takes ~0.35 s a tick
    try:
        engines.append(host_on_pty(host, 8, procs))
        engines.append(qemu_on_pty([qemu, "-M", "mps2-an385", "-kernel", str(image)], tmp_path / "qmp.sock",
                                   procs))
        assert P.decode(engines[1].hello())[1]["board_id"] == 0x00E3  # the QEMU image's id
        rr, wall = run_with_outside_boards(spec, port, list(zip((8, 9), engines, strict=True)), budget)
        stats = rr.episodes[0]
        final = rr.results[0].finals[0]
        d = float(np.abs(final - ref.final).max())
        print(f"\n{scheme}: {TICKS} ticks of N = {N} ({SHAPE}), board 8 host firmware on a pty, board 9 "
              f"QEMU, run {wall:.1f} s; max |dpos| to the all-emulated team {d:.3e} m; errors "
              f"{stats['errors']} (reference {ref_stats['errors']}); frames from the boards "
              f"{[e.frames_in for e in engines]}")
        assert stats["ticks"] == TICKS and stats["misses"] == 0 and stats["died"] == [], stats
        assert stats["slots_ok"] is True and ref_stats["slots_ok"] is True
        for e in engines:  # each serial board sent its two messages and its ACTION every tick
            assert e.frames_in >= 3 * TICKS + 1 and e.failure is None, (e.port, e.frames_in, e.failure)
        assert stats["errors"] == ref_stats["errors"], stats["rejected"]
        moved = float(np.abs(ref.final - EpisodeServer(template, EVAL_SEED_BASE, 0, TICKS).positions()).max())
        assert moved > 0.05, moved  # the team does fly: the comparison is not between two starts
        if scheme == "int8":
            assert d == 0.0
        else:
            assert d <= F32_POS_BOUND
        assert procs[1].poll() is None  # QEMU still runs: the board did not crash
    finally:
        for eng in engines:
            eng.close()
        stop_processes(procs)
