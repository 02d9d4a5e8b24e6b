"""firmware/ports/host: the board core as a POSIX program on stdin/stdout or a pty (--port).
Three instances run one tick of a 3-robot exchange with the test wiring their messages between
them, and their actions equal the exported policy run on the contract's features; HELLO names the
model; corrupt input is answered with ERROR frames and the program goes on."""

from __future__ import annotations

import os
import subprocess
import time
import tty

import numpy as np
import pytest
from port_link import Link, episode, one_tick, process_link, reference_actions, scene, sense, stop_processes
from tools import HANG_GUARD_S

from swarmform.spec import features
from swarmform.spec import protocol as P

LAYER_MS = 5000  # long: the test, not the deadline, paces the exchange


@pytest.fixture(scope="module")
def built(n10_export):
    from tools import require

    require("gcc")
    from swarmform.toolchain.host import PolicyLib, build_host_port

    d = n10_export("f32")
    return build_host_port(d), PolicyLib(d)


def _start(exe, *args):
    return subprocess.Popen([str(exe), "--timeout", str(LAYER_MS), *args], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)



def test_hello_names_the_board_and_the_model(built):
    exe, policy = built
    procs = [_start(exe, "--id", "0x5A17")]
    try:
        name, v = process_link(procs[0]).frame()
        assert name == "HELLO" and v["board_id"] == 0x5A17 and v["fw_version"] == 0x000100
        assert bytes(v["model_hash"]).hex() == policy.model_hash[:16]
        assert v["contract_version"] == features.CONTRACT_VERSION
    finally:
        stop_processes(procs)


def test_three_boards_one_tick_equal_the_reference(built):
    exe, policy = built
    robots = scene(0)
    want = reference_actions(policy, robots)
    procs = [_start(exe, "--id", str(i)) for i in range(3)]
    try:
        links = [process_link(p) for p in procs]
        assert all(link.frame()[0] == "HELLO" for link in links)
        got = one_tick(links, robots)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
        assert np.abs(got).max() > 1e-3  # a real action, not zeros
        for p in procs:  # stdin closed: the program ends by itself
            p.stdin.close()
            assert p.wait(timeout=HANG_GUARD_S) == 0  # hang guard
    finally:
        stop_processes(procs)


def test_corrupt_input_gets_error_frames_not_a_crash(built):
    exe, _ = built
    procs = [_start(exe)]
    try:
        link = process_link(procs[0])
        assert link.frame()[0] == "HELLO"
        link.send(b"\x13\x37garbage\x00")
        name, v = link.frame()
        assert name == "ERROR" and v["count"] == 1 and v["code"] != 0
        body = P.encode_body("SENSE", sense(scene(1)[0], 1))
        link.send(P.cobs_encode(body[:-1] + bytes([body[-1] ^ 0xFF])) + b"\x00")  # bad CRC
        name, v = link.frame()
        assert name == "ERROR" and v["code"] == P.ERROR_CODE["CRC"] and v["count"] == 2
        link.send(b"\x01" * 600 + b"\x00")  # longer than any frame
        name, v = link.frame()
        assert name == "ERROR" and v["code"] == P.ERROR_CODE["OVERSIZE"] and v["count"] == 3
        link.send("SENSE", sense(scene(1)[0], 1))  # before any episode: out of order
        name, v = link.frame()
        assert name == "ERROR" and v["code"] == P.ERROR_CODE["ORDER"] and v["count"] == 4
        alone = scene(2, team=1)[0]  # and it still runs a tick
        link.send("EPISODE", episode(alone))
        link.send("SENSE", sense(alone, 9))
        assert [link.frame()[0] for _ in range(3)] == ["NEIGHBOUR_MSG", "NEIGHBOUR_MSG", "ACTION"]
        assert procs[0].poll() is None
    finally:
        stop_processes(procs)


def test_the_port_option_speaks_over_a_pty(built):
    exe, policy = built
    master, slave = os.openpty()
    tty.setraw(slave)
    procs = [subprocess.Popen([str(exe), "--port", os.ttyname(slave), "--timeout", str(LAYER_MS)],
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)]
    try:
        link = Link(master, master)
        name, v = link.frame()
        assert name == "HELLO" and bytes(v["model_hash"]).hex() == policy.model_hash[:16]
        alone = scene(3, team=1)[0]
        link.send("EPISODE", episode(alone))
        link.send("SENSE", sense(alone, 4))
        frames = [link.frame() for _ in range(3)]
        assert [n for n, _ in frames] == ["NEIGHBOUR_MSG", "NEIGHBOUR_MSG", "ACTION"]
        want = reference_actions(policy, [alone])[0]
        np.testing.assert_allclose([frames[2][1]["u"], frames[2][1]["w"]], want, rtol=1e-5, atol=1e-5)
        link.send(b"\xff\xfe\x00")
        assert link.frame()[0] == "ERROR"
    finally:
        stop_processes(procs)
        os.close(master)
        os.close(slave)


def test_silent_neighbours_are_dropped_at_the_deadline(built):
    """No neighbour answers: the monotonic-clock deadline sends m1, then the ACTION, by itself."""
    exe, _ = built
    procs = [subprocess.Popen([str(exe), "--timeout", "50"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)]
    try:
        link = process_link(procs[0])
        assert link.frame()[0] == "HELLO"
        r = scene(4)[0]
        link.send("EPISODE", episode(r))
        t = time.monotonic()
        link.send("SENSE", sense(r, 5))
        assert link.frame()[1]["layer"] == 0
        assert link.frame()[1]["layer"] == 1
        name, v = link.frame()
        waited = time.monotonic() - t
        # at least the 50 ms layer-0 deadline (layer 1 waits for no one when nobody made layer 0);
        # no upper bound: link.frame()'s hang guard is it
        assert name == "ACTION" and v["tick"] == 5 and waited >= 0.045
    finally:
        stop_processes(procs)


def test_a_shape_command_over_the_serial_link_is_relayed_and_switches_the_board(built):
    """The console path of formation switching: a SHAPE frame written to a board's serial link (as
    `swarmform run` hands it to the entry board) is taken; from the next tick the board relays it
    before its layer-0 message, and from the stated tick its messages carry the new epoch and its
    slot's point of the new shape."""
    from swarmform.hil_sim.templates import builtin
    from swarmform.runtime.switching import shape_frames

    exe, _ = built
    procs = [_start(exe)]
    try:
        link = process_link(procs[0])
        assert link.frame()[0] == "HELLO"
        alone = scene(2, team=1)[0]  # no neighbour in range, in a team of 12
        n = 12
        ep = {**episode(alone), "team_size": n}
        link.send("EPISODE", ep)
        new = builtin("circular", n)
        for w in shape_frames(new, epoch=1, at=12, tick=0):
            link.send(w)
        for tick, epoch in ((10, 0), (11, 0), (12, 1)):
            link.send("SENSE", sense(alone, tick))
            out = [link.frame() for _ in range(4)]
            assert [name for name, _ in out] == ["SHAPE", "NEIGHBOUR_MSG", "NEIGHBOUR_MSG", "ACTION"]
            relay = out[0][1]
            assert (relay["tick"], relay["epoch"], relay["at"], relay["team_size"]) == (tick, 1, 12, n)
            m0 = P.decode_message(0, bytes(out[1][1]["payload"]))
            assert m0["shape"] == epoch
        slot = ep["id"]
        assert m0["q"] == pytest.approx(new.points[slot].tolist(), abs=1e-6)
    finally:
        stop_processes(procs)
