"""firmware/ports/sifive: the board core as a bare-metal rv32imc image (the ESP32-C3's ISA and
flags, int8) under qemu-system-riscv32 -machine sifive_e, speaking the protocol over the emulated
SiFive UART0 on QEMU's stdio.  It sends HELLO with the model's hash and runs ticks of a 3-robot
exchange against two host-port boards (the test wires the messages between them); every action
equals three host-port boards' bit for bit, also after corrupt input got ERROR frames.  The 16 KB
DTIM holds .data, .bss and the stack: QEMU's memory after the run shows how deep the stack went."""

from __future__ import annotations

import json
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from port_link import (
    assert_bad_frames_answered,
    episode,
    host_board,
    host_reference,
    one_tick,
    process_link,
    scene,
    sense,
    stop_processes,
)
from tools import HANG_GUARD_S

from swarmform.spec import features

pytestmark = pytest.mark.toolchain

BOARD_ID = 0x00C3
RAM, RAM_SIZE = 0x80000000, 16 << 10  # the sifive_e DTIM (QEMU refuses any other size)


@pytest.fixture(scope="module")
def built(n10_export):
    from tools import require

    require("gcc")
    qemu = require("qemu-system-riscv32")
    cc = require("riscv64-unknown-elf-gcc")
    from swarmform.toolchain.host import PolicyLib, build_host_port
    from swarmform.toolchain.rv32 import build_sifive_port

    d = n10_export("int8")
    return qemu, build_sifive_port(d, cc), build_host_port(d), PolicyLib(d)


def _qemu(qemu, image, qmp=None):
    # the UART on a plain stdio chardev (no monitor mux: 0x01 is data, not an escape)
    cmd = [qemu, "-machine", "sifive_e", "-nodefaults", "-display", "none",
           "-chardev", "stdio,id=uart0,signal=off", "-serial", "chardev:uart0", "-kernel", str(image)]
    if qmp is not None:
        cmd += ["-qmp", f"unix:{qmp},server=on,wait=off"]
    return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)





def _lone_tick(link, robot, tick) -> np.ndarray:
    """A tick whose neighbours never answer: m0, m1 each at the layer deadline, then the ACTION."""
    link.send("EPISODE", episode(robot))
    link.send("SENSE", sense(robot, tick))
    for layer in (0, 1):
        name, v = link.frame(HANG_GUARD_S)
        assert name == "NEIGHBOUR_MSG" and v["layer"] == layer and v["tick"] == tick, (name, v)
    name, v = link.frame(HANG_GUARD_S)
    assert name == "ACTION" and v["tick"] == tick, (name, v)
    return np.array([v["u"], v["w"]], np.float32)


def _symbols(image) -> dict[str, int]:
    from tools import require

    out = subprocess.run([require("riscv64-unknown-elf-nm"), str(image)], capture_output=True, text=True,
                         check=True).stdout
    return {f[2]: int(f[0], 16) for f in (line.split() for line in out.splitlines()) if len(f) == 3}


def _qmp(path, *commands) -> list[dict]:
    """Each command's answer from QEMU's QMP socket (after the capabilities handshake)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(HANG_GUARD_S)
        s.connect(str(path))
        f = s.makefile("rw")
        json.loads(f.readline())  # the greeting
        answers = []
        for cmd in [{"execute": "qmp_capabilities"}, *commands]:
            f.write(json.dumps(cmd) + "\n")
            f.flush()
            while "return" not in (msg := json.loads(f.readline())) and "error" not in msg:
                pass  # events
            answers.append(msg)
        return answers[1:]


def test_image_fits_the_fe310(built):
    """Everything in RAM (.data, .bss, the stack reservation) fits the 16 KB DTIM: the link checks
    it (picolibc.ld's .stack section), this reads it back."""
    from tools import require

    _, image, _, _ = built
    size = require("riscv64-unknown-elf-size")
    text, data, bss = map(int, subprocess.run([size, str(image)], capture_output=True, text=True,
                                              check=True).stdout.splitlines()[1].split()[:3])
    sym = _symbols(image)  # size's bss counts the .stack reservation (a NOLOAD section) too
    print(f"int8 image: text {text}, data {data}, bss {bss} (.bss {sym['__bss_size']} + stack "
          f"{sym['__stack_size']}); RAM used {sym['__bss_end'] - RAM + sym['__stack_size']} of {RAM_SIZE}")
    assert sym["_start"] == 0x20400000  # where QEMU's mask ROM jumps
    assert sym["__stack"] == RAM + RAM_SIZE and sym["__data_start"] == RAM
    assert data + bss == sym["__bss_end"] - RAM + sym["__stack_size"] <= RAM_SIZE


def test_firmware_build_target(built, n10_export, tmp_path):
    from tools import require

    require("riscv64-unknown-elf-size")
    from swarmform.toolchain import firmware_build

    assert "qemu-rv32" in firmware_build.BUILD_TARGETS
    art, rows = firmware_build.build("qemu-rv32", n10_export("int8"), tmp_path)
    assert art == tmp_path / "image.elf" and art.is_file()
    assert rows[-1]["text"] > 0 and rows[-1]["bss"] > 0
    print(firmware_build.format_table("qemu-rv32", art, rows))


def test_emulated_board_runs_ticks_like_the_host(built, tmp_path):
    qemu, image, host, policy = built
    scenes = [scene(seed) for seed in range(4)]  # a fresh EPISODE each time; the 4th after the errors
    want = host_reference(host, scenes)
    lone = [host_board(host, 0, timeout_ms=50)]  # the same board alone: only the deadline differs
    try:
        assert process_link(lone[0]).frame()[0] == "HELLO"
        want_lone = _lone_tick(process_link(lone[0]), scenes[0][0], 5)
    finally:
        stop_processes(lone)
    sockdir = tempfile.TemporaryDirectory()  # a short path: a unix socket's is at most 107 bytes
    qmp = Path(sockdir.name) / "qmp"
    procs = [_qemu(qemu, image, qmp)]
    try:
        procs += [host_board(host, i) for i in (1, 2)]
        links = [process_link(p) for p in procs]
        name, v = links[0].frame(timeout=HANG_GUARD_S)
        assert name == "HELLO" and v["board_id"] == BOARD_ID
        assert bytes(v["model_hash"]).hex() == policy.model_hash[:16]
        assert v["contract_version"] == features.CONTRACT_VERSION
        assert all(link.frame()[0] == "HELLO" for link in links[1:])

        def tick(t):
            start = time.monotonic()
            got = one_tick(links, scenes[t], tick=t + 1, timeout=HANG_GUARD_S)
            print(f"int8 tick {t + 1} through the emulated rv32 board: {time.monotonic() - start:.3f} s, "
                  f"action {got[0]}")
            np.testing.assert_array_equal(got, want[t])
            assert np.abs(got[0]).max() > 1e-3

        for t in range(3):
            tick(t)
        assert_bad_frames_answered(links[0])  # corrupt input: ERROR frames, and it goes on
        tick(3)
        # neighbours that never answer: the mtime clock brings the layer-0 deadline (5 s); layer 1
        # then waits for no one
        start = time.monotonic()
        got = _lone_tick(links[0], scenes[0][0], 5)
        print(f"int8 tick 5, no neighbour answers: {time.monotonic() - start:.1f} s (one 5 s deadline), "
              f"action {got}")
        np.testing.assert_array_equal(got, want_lone)
        assert procs[0].poll() is None

        # how deep the stack went: QEMU's RAM starts zeroed, so the lowest non-zero word between
        # .bss and the top of RAM is as far down as the stack was ever written
        dump = tmp_path / "ram.bin"
        ans = _qmp(qmp, {"execute": "pmemsave", "arguments": {"val": RAM, "size": RAM_SIZE,
                                                               "filename": str(dump)}})
        assert "return" in ans[0], ans
        sym = _symbols(image)
        words = np.frombuffer(dump.read_bytes(), np.uint32)
        lo = (sym["__bss_end"] - RAM) // 4
        used = np.flatnonzero(words[lo:])
        depth = RAM_SIZE - (lo + used[0]) * 4 if used.size else 0
        print(f"stack high water {depth} B of the {sym['__stack_size']} B reserved "
              f"({RAM + RAM_SIZE - sym['__bss_end']} B free above .bss)")
        assert 0 < depth <= sym["__stack_size"]
    finally:
        stop_processes(procs)
        sockdir.cleanup()


def test_float_export_is_refused(n10_export):
    from swarmform.spec.errors import InputError
    from swarmform.toolchain.rv32 import build_sifive_port

    with pytest.raises(InputError, match="int8 only"):
        build_sifive_port(n10_export("f32"))


def test_the_image_joins_a_zenoh_team_like_the_mps2_image(built, n10_export, tmp_path):
    """Board 9 of an N = 10 lockstep run is the rv32imc image under QEMU, its UART on a pty joined
    through SerialEngine (as `swarmform bridge` joins a real board): int8 final positions equal the
    all-native team's exactly."""
    pytest.importorskip("serial")
    from port_link import run_with_outside_boards
    from test_bridge import qemu_on_pty

    from swarmform.hil_sim.benchmark import EVAL_SEED_BASE
    from swarmform.hil_sim.server import EpisodeServer, RadioConfig
    from swarmform.hil_sim.templates import builtin
    from swarmform.runtime.engine import open_engine
    from swarmform.runtime.local import run_local
    from swarmform.runtime.run import RunSpec, free_port

    qemu, image, _, _ = built
    n, ticks, layer_ms = 10, 40, 5000  # the image's layer timeout (QEMU_LAYER_TIMEOUT_MS)
    export = n10_export("int8")
    template = builtin("circular", n)
    server = EpisodeServer(template, EVAL_SEED_BASE, 0, ticks, noise=None, radio=RadioConfig())
    ref, _ = run_local(server, [open_engine("native", export, i, layer_ms) for i in range(n)],
                       layer_timeout_ms=layer_ms)
    port = free_port()
    spec = RunSpec(n=n, templates=[template], model=export, backend="native", external=(9,),
                   listen=f"tcp/127.0.0.1:{port}", horizon=ticks, run="rv32", status=False,
                   join_timeout_s=HANG_GUARD_S, layer_timeout_ms=layer_ms)
    procs, engines = [], []
    try:
        engines.append(qemu_on_pty([qemu, "-machine", "sifive_e", "-kernel", str(image)], tmp_path / "qmp",
                                   procs))
        rr, wall = run_with_outside_boards(spec, port, [(9, engines[0])], HANG_GUARD_S + 2.0 * ticks)
    finally:
        for eng in engines:
            eng.close()
        stop_processes(procs)
    stats = rr.episodes[0]
    d = float(np.abs(rr.results[0].finals[0] - ref.final).max())
    print(f"\nrv32 board 9 in an N = {n} team: {ticks} ticks in {wall:.1f} s, max |dpos| {d:.1e} m")
    assert stats["ticks"] == ticks and stats["misses"] == 0 and stats["died"] == [], stats
    assert engines[0].frames_in >= 3 * ticks + 1
    assert d == 0.0
