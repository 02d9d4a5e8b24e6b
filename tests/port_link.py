"""Talking to a port (a process, a pty, QEMU's serial) in wire frames, with a timeout on every
read, and the 3-robot exchange whose reference is the exported policy on the contract's
features (as in tests/test_board.py).  Shared by test_host_port.py and test_qemu_port.py."""

from __future__ import annotations

import os
import select
import time

import numpy as np
from test_obs import py_observe
from tools import HANG_GUARD_S

from swarmform.spec import protocol as P

H = 32


class Link:
    """Frames from a readable fd, bytes to a writable one."""

    def __init__(self, rfd: int, wfd: int):
        self.rfd, self.wfd, self.buf = rfd, wfd, b""

    def send(self, name_or_wire, values=None):
        wire = P.encode(name_or_wire, values) if values is not None else name_or_wire
        os.write(self.wfd, wire)

    def frame(self, timeout: float = HANG_GUARD_S) -> tuple[str, dict]:
        end = time.monotonic() + timeout
        while b"\x00" not in self.buf:
            left = end - time.monotonic()
            if left <= 0 or not select.select([self.rfd], [], [], left)[0]:
                raise TimeoutError(f"no frame within {timeout} s (have {self.buf[:40]!r})")
            chunk = os.read(self.rfd, 4096)
            if not chunk:
                raise EOFError("the port closed its output")
            self.buf += chunk
        wire, self.buf = self.buf.split(b"\x00", 1)
        return P.decode(wire)


def scene(seed: int = 0, team: int = 3):
    """`team` robots within sensing range of each other: positions, headings, velocities, z, points
    (one tick: the placement still sits on each robot, so its target is its own point)."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.4, 0.4, (team, 2))
    th = rng.uniform(-np.pi, np.pi, team)
    vel = rng.normal(0, 0.1, (team, 2))
    z = rng.normal(0, 1, (team, 4)).astype(np.float32)
    q = rng.uniform(-0.3, 0.3, (team, 2)).astype(np.float32)  # each robot's starting slot's point

    def body(i, v):
        c, s = np.cos(th[i]), np.sin(th[i])
        return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]], np.float32)

    robots = []
    for i in range(team):
        others = [j for j in range(team) if j != i]
        robots.append({
            "rel_pos": np.array([body(i, pos[j] - pos[i]) for j in others], np.float32).reshape(-1, 2),
            "rel_heading": np.array([th[j] - th[i] for j in others], np.float32),
            "vel_body": body(i, vel[i]), "prev_action": np.zeros(2, np.float32), "z": z[i], "slot": i,
            "msg_slot": np.array(others, np.uint8), "have": np.ones(team - 1, np.uint8),
            "q": q[i], "msg_q": q[others].reshape(-1, 2), "target": q[i].copy(), "team_size": team})
    for r in robots:  # what the neighbours' m0 messages carry
        r["msg_v"] = np.array([robots[j]["vel_body"] for j in r["msg_slot"]], np.float32).reshape(-1, 2)
        r["msg_z"] = np.array([robots[j]["z"] for j in r["msg_slot"]], np.float32).reshape(-1, 4)
    return robots


def episode(r) -> dict:
    return {"team_size": r["team_size"], "id": r["slot"], "z": r["z"].tolist(), "q": r["q"].tolist()}


def sense(r, tick: int) -> dict:
    return {"tick": tick, "vel_body": r["vel_body"].tolist(),
            "nbr": [{"id": int(i), "rel_pos": p.tolist(), "rel_heading": float(h)}
                    for i, p, h in zip(r["msg_slot"], r["rel_pos"], r["rel_heading"], strict=True)]}


def reference_actions(policy, robots) -> np.ndarray:
    """Every robot's action after one tick (f32 scheme), all neighbours' messages delivered."""
    k = policy.k_max
    obs = [py_observe(r) for r in robots]
    m0 = [policy.stage_a(node[None])[0] for _, _, node, _ in obs]
    rows = []
    for r, (kept, valid, _, edge) in zip(robots, obs, strict=True):
        keep = np.flatnonzero(kept)
        mask = np.zeros(k, np.uint8)
        mask[:len(keep)] = valid[keep]
        e = np.zeros((k, edge.shape[1]), np.float32)
        e[:len(keep)] = edge[keep]
        rows.append((keep, mask, e, [int(r["msg_slot"][j]) for j in keep]))

    def gather(ms, slots):
        nb = np.zeros((k, H), np.float32)
        for row, s in enumerate(slots):
            nb[row] = ms[s]
        return nb

    m1 = [policy.stage_b(m0[i][None], gather(m0, s)[None], e[None], mask[None])[0]
          for i, (_, mask, e, s) in enumerate(rows)]
    h0 = np.zeros((1, H), np.float32)
    acts = [policy.stage_c(m1[i][None], gather(m1, s)[None], e[None], mask[None], h0)[0][0]
            for i, (_, mask, e, s) in enumerate(rows)]
    return np.array(acts, np.float32)


def one_tick(links: list[Link], robots, tick: int = 1, timeout: float = HANG_GUARD_S) -> np.ndarray:
    """EPISODE and SENSE to every board, each board's m0 then m1 forwarded to the others (the test
    is the radio), and every board's ACTION back as (u, w)."""
    for link, r in zip(links, robots, strict=True):
        link.send("EPISODE", episode(r))
        link.send("SENSE", sense(r, tick))
    for layer in (0, 1):
        msgs = []
        for link in links:
            name, v = link.frame(timeout)
            assert name == "NEIGHBOUR_MSG" and v["layer"] == layer and v["tick"] == tick, (name, v)
            msgs.append(v)
        for i, link in enumerate(links):
            for j, v in enumerate(msgs):
                if j != i:
                    link.send("NEIGHBOUR_MSG", {f: v[f] for f in ("tick", "layer", "sender", "payload")})
    acts = []
    for link in links:
        name, v = link.frame(timeout)
        assert name == "ACTION" and v["tick"] == tick, (name, v)
        acts.append([v["u"], v["w"]])
    return np.array(acts, np.float32)


def stop_processes(procs) -> None:
    """Kill whatever still runs and close its pipes: no board process outlives a test."""
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=HANG_GUARD_S)  # hang guard: killed above
        for f in (p.stdin, p.stdout, p.stderr):
            if f is not None:
                f.close()


# ---- a Zenoh run with some boards joined from outside (serial, QEMU, rp2040js) -----------------------
def wait_listening(port: int, timeout: float) -> None:
    """Until something accepts on 127.0.0.1:port (the run's router), or TimeoutError."""
    import socket

    end = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()  # one try: not a limit
            return
        except OSError:
            if time.monotonic() > end:
                raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s") from None
            time.sleep(0.05)


def run_with_outside_boards(spec, port: int, boards: list, budget: float):
    """runtime.run.run(spec) on a thread, with each (index, engine) of `boards` served into it by
    runtime.board.serve on a thread of its own (as `swarmform bridge` does); (RunResult, wall s).
    The first error of the world or of a board is raised; `budget` is a hang guard only."""
    import threading

    from swarmform.runtime.board import serve
    from swarmform.runtime.run import run

    endpoint = f"tcp/127.0.0.1:{port}"
    out: dict = {}

    def world():
        try:
            out["rr"] = run(spec)
        except BaseException as exc:  # noqa: BLE001 - raised below
            out["world"] = exc

    def bridge(index, eng):
        try:
            serve(endpoint, spec.run, [(index, eng)], spec.layer_timeout_ms, max_s=budget)
        except BaseException as exc:  # noqa: BLE001 - raised below
            out[f"board {index}"] = exc

    t0 = time.monotonic()
    w = threading.Thread(target=world, name="world", daemon=True)
    w.start()
    threads = []
    try:
        wait_listening(port, HANG_GUARD_S)
        for index, eng in boards:
            threads.append(threading.Thread(target=bridge, args=(index, eng), name=f"board {index}",
                                            daemon=True))
            threads[-1].start()
        w.join(timeout=budget)
        assert not w.is_alive(), f"the run did not finish within {budget:.0f} s"
        wall = time.monotonic() - t0
        for key in [*(f"board {i}" for i, _ in boards), "world"]:
            if key in out:
                raise out[key]
    finally:
        for t in threads:
            t.join(timeout=HANG_GUARD_S)  # hang guard: the world's stop ends serve
    assert not any(t.is_alive() for t in threads), [t.name for t in threads if t.is_alive()]
    return out["rr"], wall


# ---- host-port boards as the emulated boards' neighbours and reference ---------------------------------
def host_board(exe, board_id: int, timeout_ms: int = 5000):
    """The host port program (`swarmform-board`) on pipes, with its layer timeout."""
    import subprocess

    return subprocess.Popen([str(exe), "--id", str(board_id), "--timeout", str(timeout_ms)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def process_link(p) -> Link:
    """Frames from a process's stdout, bytes to its stdin."""
    return Link(p.stdout.fileno(), p.stdin.fileno())


def host_reference(exe, scenes) -> list[np.ndarray]:
    """The 3-robot ticks of `scenes` (one EPISODE each) on three host-port boards: what an emulated
    board in robot 0's place must answer."""
    procs = [host_board(exe, i) for i in range(3)]
    try:
        links = [process_link(p) for p in procs]
        assert all(link.frame()[0] == "HELLO" for link in links)
        return [one_tick(links, robots, tick=t + 1) for t, robots in enumerate(scenes)]
    finally:
        stop_processes(procs)


def assert_bad_frames_answered(link: Link) -> None:
    """Garbage and an oversize frame each get an ERROR frame (counted 1 and 2), so the board goes on."""
    link.send(b"\x13\x37garbage\x00")
    name, v = link.frame(timeout=HANG_GUARD_S)
    assert name == "ERROR" and v["count"] == 1
    link.send(b"\x01" * 600 + b"\x00")
    name, v = link.frame(timeout=HANG_GUARD_S)
    assert name == "ERROR" and v["code"] == P.ERROR_CODE["OVERSIZE"] and v["count"] == 2
