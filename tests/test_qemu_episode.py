"""Emulated proof (issue 5, item 4): one closed-loop episode of N = 10 in hil_sim's World,
robot 0 controlled by the bare-metal mps2-an385 image under QEMU (`-serial pty`, spoken to with
pyserial), robots 1..9 by host-port boards of the same export.  The test is the world (it sends
each board its SENSE and applies the ACTIONs) and the radio (each NEIGHBOUR_MSG goes to every
board whose robot has the sender inside r_comm; the boards keep their K_MAX nearest themselves).

The host build's answer for robot 0 in the same closed loop is a shadow host-port board that gets
exactly the frames the QEMU board gets (its own messages are not sent on): every tick its action
must equal QEMU's, bit for bit for int8 (messages too), within 1e-5 for f32.

The episode is the first HORIZON ticks (100 by default, see below) of seed 0 on the circular shape.

QEMU starts paused (-S) with a QMP socket, so the pty is open before the image sends HELLO; `cont`
over QMP starts it.  Every read has a timeout and QEMU is killed in finally.
"""

from __future__ import annotations

import json
import os
import re
import select
import socket
import subprocess
import time

import numpy as np
import pytest
import torch
from port_link import Link, stop_processes
from tools import HANG_GUARD_S

from swarmform.hil_sim.templates import builtin
from swarmform.hil_sim.world import World
from swarmform.spec import protocol as P
from swarmform.trainer.observe import body_velocity

pytestmark = pytest.mark.toolchain

N = 10
# The benchmark horizon for N <= 10 is 300 ticks (spec.world.horizon_for), but the emulated
# UART is slow (QEMU hands the guest a byte at a time; a tick moves ~2-3 KB to the board): measured
# 0.12-0.34 s a tick on this 2-core box, so the default is the first 100 ticks (under a minute).
# SWARMFORM_QEMU_EPISODE_TICKS=300 runs the whole benchmark episode (measured: f32 102 s, int8 53 s).
HORIZON = int(os.environ.get("SWARMFORM_QEMU_EPISODE_TICKS", "100"))
SHAPE = "circular"
F32_BOUND = 1e-5


@pytest.fixture(scope="module", params=["f32", "int8"])
def built(request, n10_export):
    from tools import require

    require("gcc")
    qemu = require("qemu-system-arm")
    cc = require("arm-none-eabi-gcc")
    serial = pytest.importorskip("serial")
    from swarmform.toolchain.host import build_host_port, build_qemu_port

    d = n10_export(request.param)
    return request.param, qemu, build_qemu_port(d, cc), build_host_port(d), serial


class SerialLink(Link):
    """A Link over a pyserial port (the QEMU board's pty)."""

    def __init__(self, ser):
        super().__init__(ser.fileno(), ser.fileno())
        self.ser = ser

    def send(self, name_or_wire, values=None):
        self.ser.write(P.encode(name_or_wire, values) if values is not None else name_or_wire)
        self.ser.flush()

    def recv(self) -> bytes:
        return self.ser.read(max(1, self.ser.in_waiting))


class ProcLink(Link):
    def __init__(self, p):
        super().__init__(p.stdout.fileno(), p.stdin.fileno())

    def recv(self) -> bytes:
        return os.read(self.rfd, 4096)


def next_frame(links, timeout: float) -> tuple[int, str, dict]:
    """The next whole frame from any of the links: (index, name, values)."""
    end = time.monotonic() + timeout
    while True:
        for i, link in enumerate(links):
            if b"\x00" in link.buf:
                wire, link.buf = link.buf.split(b"\x00", 1)
                return (i, *P.decode(wire))
        left = end - time.monotonic()
        ready = select.select([link.rfd for link in links], [], [], max(left, 0))[0] if left > 0 else []
        if not ready:
            raise TimeoutError(f"no frame from any board within {timeout} s")
        for link in links:
            if link.rfd in ready:
                chunk = link.recv()
                if not chunk:
                    raise EOFError("a board closed its output")
                link.buf += chunk


def _read_line(fd: int, timeout: float, pattern: bytes) -> re.Match:
    end, buf = time.monotonic() + timeout, b""
    while (m := re.search(pattern, buf)) is None:
        left = end - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            raise TimeoutError(f"QEMU did not print {pattern!r} within {timeout} s (got {buf!r})")
        chunk = os.read(fd, 4096)
        if not chunk:
            raise EOFError(f"QEMU exited before printing {pattern!r} (got {buf!r})")
        buf += chunk
    return m


def _qmp_cont(path, timeout: float = HANG_GUARD_S) -> None:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(str(path))
        f = s.makefile("rwb")
        json.loads(f.readline())  # the greeting
        for cmd in ("qmp_capabilities", "cont"):
            f.write(json.dumps({"execute": cmd}).encode() + b"\n")
            f.flush()
            while "return" not in (reply := json.loads(f.readline())):
                if "error" in reply:
                    raise RuntimeError(f"QMP {cmd}: {reply}")


def _host(exe, i):
    return subprocess.Popen([str(exe), "--id", str(i), "--timeout", "5000"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_emulated_board_flies_an_episode_like_the_host(built, tmp_path):
    scheme, qemu, image, host, serial = built
    world = World(N)
    world.reset(builtin(SHAPE, N), seed=0, episodes=1)
    slot = world.slot[0].tolist()
    qmp = tmp_path / "qmp.sock"
    procs, ser = [], None
    try:
        procs.append(subprocess.Popen(
            [qemu, "-M", "mps2-an385", "-nodefaults", "-display", "none", "-S",
             "-qmp", f"unix:{qmp},server=on,wait=off", "-serial", "pty", "-kernel", str(image)],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT))
        pts = _read_line(procs[0].stdout.fileno(), HANG_GUARD_S, rb"char device redirected to (/dev/pts/\d+)")
        ser = serial.Serial(pts.group(1).decode(), 115200, timeout=HANG_GUARD_S,
                            write_timeout=HANG_GUARD_S)
        _qmp_cont(qmp)
        # boards: 0 QEMU (robot 0), 1 the shadow host board of robot 0, 2.. host boards of robots 1..9
        procs += [_host(host, i) for i in range(N)]
        links = [SerialLink(ser)] + [ProcLink(p) for p in procs[1:]]
        robot = [0, 0, *range(1, N)]
        for b, link in enumerate(links):
            _, name, v = next_frame([link], HANG_GUARD_S)
            assert name == "HELLO" and (b > 0 or v["board_id"] == 0x00E3), (b, name, v)
        for b, link in enumerate(links):
            r = robot[b]
            link.send("EPISODE", {"team_size": N, "id": slot[r], "z": world.z[0, r].tolist(),
                                  "q": world.templates[0].points[slot[r]].tolist()})
        got, shadow, worst, start = [], [], 0.0, time.monotonic()
        slowest = 0.0
        for t in range(1, HORIZON + 1):
            tick_start = time.monotonic()
            sensed = world.sense()
            mask = sensed.mask[0].numpy()
            vb = body_velocity(world)[0].tolist()
            for b, link in enumerate(links):
                r = robot[b]
                link.send("SENSE", {"tick": t, "vel_body": vb[r], "nbr": [
                    {"id": slot[j], "rel_pos": sensed.rel_pos[0, r, j].tolist(),
                     "rel_heading": float(sensed.rel_heading[0, r, j])} for j in np.flatnonzero(mask[r])]})
            acts: dict[int, list[float]] = {}
            sent: dict[tuple[int, int], dict] = {}
            while len(acts) < len(links):
                b, name, v = next_frame(links, HANG_GUARD_S)
                assert v.get("tick") == t, (t, b, name, v)
                if name == "ACTION":
                    assert b not in acts
                    acts[b] = [v["u"], v["w"]]
                    continue
                assert name == "NEIGHBOUR_MSG", (t, b, name, v)
                msg = {f: v[f] for f in ("tick", "layer", "sender", "payload")}
                sent[b, v["layer"]] = msg
                if b == 1:
                    continue  # the shadow listens only
                r = robot[b]
                for c, link in enumerate(links):  # the radio: every robot with r inside r_comm
                    if mask[robot[c], r]:
                        link.send("NEIGHBOUR_MSG", msg)
            if scheme == "int8":
                for layer in (0, 1):
                    assert sent[0, layer] == sent[1, layer], (t, layer)
            got.append(acts[0])
            shadow.append(acts[1])
            worst = max(worst, float(np.abs(np.subtract(acts[0], acts[1])).max()))
            action = torch.tensor([[acts[0], *(acts[b] for b in range(2, len(links)))]], dtype=world.dtype)
            world.step(action)
            slowest = max(slowest, time.monotonic() - tick_start)
        wall = time.monotonic() - start
        got, shadow = np.array(got), np.array(shadow)
        print(f"{scheme}: {HORIZON} ticks of N = {N} ({SHAPE}), robot 0 on QEMU, {wall:.1f} s "
              f"({wall / HORIZON * 1e3:.0f} ms a tick, slowest {slowest:.2f} s); "
              f"max |action diff| to the host build {worst:.1e}")
        # no wall-clock assertion: a message lost to the boards' 5 s layer deadline shows in the
        # parity checks below (and in next_frame's tick check)
        if scheme == "int8":
            np.testing.assert_array_equal(got, shadow)
        else:
            np.testing.assert_allclose(got, shadow, rtol=0, atol=F32_BOUND)
        assert np.abs(got).max() > 1e-2 and np.abs(np.diff(got, axis=0)).max() > 1e-3  # it does act
        assert procs[0].poll() is None
    finally:
        if ser is not None:
            ser.close()
        stop_processes(procs)
