"""The RP2040 in the loop (runtime/emulated.py): the Pico SDK image of firmware/ports/pico, booted by
rp2040js with the B1 boot ROM, is a board of a Zenoh team.  Each test runs twice, once per host
link: `uart` (the `--link uart --core 0` image, UART0) and `usb` (`--link usb --core 0`, USB CDC
through rp2040js's USB host model: TinyUSB's IRQ shares core 0 with the port loop).

1. One emulated board alone: its HELLO carries the export's model hash; EPISODE + SENSE give its
   layer-0 NEIGHBOUR_MSG.  UART: the runner's stats show the firmware set UART0 to the link's
   baud rate and the wire was paced at it (emulated time >= the bytes' character times).  USB: the
   device was enumerated and DTR raised before the HELLO, and the frames went in bulk packets.
2. A lockstep N = 10 episode on `swarmform run`'s machinery (runtime.run.run) with boards 0 and 3
   emulated RP2040s (Rp2040Engine + runtime.board.serve, as `--emulate rp2040:0,3` or
   `--emulate rp2040-usb:0,3` starts them) and the other eight native engines in worker processes:
   int8 final positions bit-exact against the all-native team in one process
   (runtime.local.run_local), over TICKS >= 100 ticks (UART0 paced at 921600 8N1 in emulated time).

3. Late, early, repeated and out-of-order neighbour frames (the UART image as shipped: 921600 baud,
   the layer timeout of ports/common/link_timing.h, the bytes paced at the baud in emulated time):
   a SENSE with 8 neighbours and those neighbours' layer-0 and layer-1 frames, some after the
   board's own layer deadline has passed, some before its SENSE, some twice or from an older tick;
   every tick ends in an ACTION and the board sends no ERROR (an ORDER before firmware/core/board.c
   kept a neighbour cache), and no byte waited on a full RX FIFO (the port's RX interrupt ring).

The SDK tarball and the boot ROM are no registry packages: found in $SWARMFORM_DEPS or ../shared/deps
beside the checkout (as tests/test_pico_build.py), else the tests skip, or fail under
SWARMFORM_REQUIRE_TOOLCHAINS on a machine that names its deps folder (tools.require_dep); node,
cmake and arm-none-eabi-gcc are required as usual.  The runner's
node_modules are installed by `npm ci` on first use.  Every wait is bounded (HANG_GUARD_S).
"""

from __future__ import annotations

import os
import queue

import numpy as np
import pytest
from tools import HANG_GUARD_S, require

from swarmform.hil_sim.benchmark import EVAL_SEED_BASE
from swarmform.hil_sim.server import EpisodeServer, RadioConfig
from swarmform.hil_sim.templates import builtin
from swarmform.spec import link_timing as L
from swarmform.spec import protocol as P

pytestmark = pytest.mark.toolchain

N = 10
SHAPE = "circular"
EMULATED = (0, 3)
TICKS = int(os.environ.get("SWARMFORM_RP2040_EPISODE_TICKS", "100"))
LAYER_MS = 5000  # the run's lockstep default; the image is built with it


@pytest.fixture(scope="session", params=["uart", "usb"])
def link(request):
    return request.param


def _sdk_image(n10_export, layer_ms, link: str):
    """The int8 n10 export built as an SDK image for rp2040js (skips where a tool is missing)."""
    require("node")
    require("cmake")
    require("arm-none-eabi-gcc")
    from tools import require_dep

    from swarmform.runtime import emulated
    from swarmform.toolchain import pico_build

    require_dep(pico_build.find_sdk, "Pico SDK")
    require_dep(emulated.find_bootrom, "RP2040 boot ROM")
    emulated.ensure_runner()
    return emulated.build_image(n10_export("int8"), layer_ms, link=link)


@pytest.fixture(scope="session")
def rp2040_image(n10_export, link):
    """The int8 n10 export as an SDK image for rp2040js (host link `link`, loop on core 0), built
    once per link."""
    return _sdk_image(n10_export, LAYER_MS, link)


def test_one_emulated_board_says_hello_and_answers(rp2040_image, link, n10_export):
    from swarmform.runtime.emulated import Rp2040Engine
    from swarmform.toolchain import manifest

    eng = Rp2040Engine(rp2040_image, layer_timeout_ms=LAYER_MS, hello_timeout_s=HANG_GUARD_S, link=link)
    try:
        name, hello = P.decode(eng.hello())
        full = manifest.read(n10_export("int8")).doc["model"]["hash"]
        assert name == "HELLO" and bytes(hello["model_hash"]).hex() == full[:2 * P.MODEL_HASH_BYTES]
        assert eng.backend == "rp2040js"
        got: queue.Queue = queue.Queue()
        eng.attach(got.put)
        eng.feed(P.encode("EPISODE", {"team_size": 3, "id": 0, "z": [0.1, 0.2, 0.3, 0.4],
                                      "q": [0.0, 0.3]}), 0)
        eng.feed(P.encode("SENSE", {"tick": 7, "vel_body": [0.0, 0.0], "nbr": [
            {"id": 1, "rel_pos": [0.1, 0.0], "rel_heading": 0.0},
            {"id": 2, "rel_pos": [0.0, 0.1], "rel_heading": 0.5}]}), 0)
        name, v = P.decode(got.get(timeout=HANG_GUARD_S))
        assert name == "NEIGHBOUR_MSG" and (v["tick"], v["layer"], v["sender"]) == (7, 0, 0), v
    finally:
        eng.close()
    s = eng.stats
    assert s is not None and s["clk_sys"] == 125_000_000 and s["link"] == link, s
    if link == "uart":
        baud = L.UART0_BAUD  # uart_init(uart0, LINK_UART0_BAUD)'s divider, within 1 %
        assert abs(s["fw_baud"] - baud) < baud * 0.01, s
        # every byte spent its character time on the wire (each direction its own), in emulated time
        assert s["nanos"] >= max(s["rx_bytes"], s["tx_bytes"]) * 10e9 / baud, s
    else:  # enumerated, DTR raised (the HELLO waits for it), the frames in bulk packets both ways
        assert 0 < s["usb_connected_nanos"] < s["nanos"], s
        assert s["rx_bytes"] > 0 and s["usb_out_packets"] >= -(-s["rx_bytes"] // 64), s
        assert s["tx_frames"] == 2 and s["usb_in_packets"] >= -(-s["tx_bytes"] // 64), s


def test_a_team_with_two_emulated_rp2040s_flies_like_the_native_one(rp2040_image, link, n10_export):
    from port_link import run_with_outside_boards

    from swarmform.runtime.emulated import Rp2040Engine
    from swarmform.runtime.engine import open_engine
    from swarmform.runtime.local import run_local
    from swarmform.runtime.run import RunSpec, free_port

    export = n10_export("int8")
    template = builtin(SHAPE, N)
    server = EpisodeServer(template, EVAL_SEED_BASE, 0, TICKS, noise=None, radio=RadioConfig())
    ref, ref_stats = run_local(server, [open_engine("native", export, i, LAYER_MS) for i in range(N)],
                               layer_timeout_ms=LAYER_MS)

    port = free_port()
    spec = RunSpec(n=N, templates=[template], model=export, backend="native", external=EMULATED,
                   listen=f"tcp/127.0.0.1:{port}", horizon=TICKS, run="rp2040js", status=False,
                   join_timeout_s=HANG_GUARD_S, layer_timeout_ms=LAYER_MS, deadline_s=HANG_GUARD_S)
    engines = []
    budget = HANG_GUARD_S + TICKS * 10.0  # a hang guard only
    try:
        for _ in EMULATED:
            # idle="wall": while a board waits its clock runs with the wall clock, as a real board's
            # does, so a layer close that races a late delivery can never leave it waiting forever
            engines.append(Rp2040Engine(rp2040_image, idle="wall", layer_timeout_ms=LAYER_MS,
                                        hello_timeout_s=HANG_GUARD_S, link=link))
        rr, wall = run_with_outside_boards(spec, port, list(zip(EMULATED, engines, strict=True)), budget)
    finally:
        for eng in engines:
            eng.close()
    stats = rr.episodes[0]
    final = rr.results[0].finals[0]
    d = float(np.abs(final - ref.final).max())
    cyc = [e.stats["cycles"] for e in engines]
    print(f"\nint8: {TICKS} ticks of N = {N} ({SHAPE}), boards {EMULATED} rp2040js over {link}, "
          f"run {wall:.1f} s; "
          f"max |dpos| to the all-native team {d:.3e} m; emulated cycles {cyc}, "
          f"{sum(cyc) / max(wall, 1e-9) / 1e6:.1f} M cycles per wall s (both boards); "
          f"frames from the boards {[e.frames_in for e in engines]}")
    assert stats["ticks"] == TICKS and stats["misses"] == 0 and stats["died"] == [], stats
    assert stats["slots_ok"] is True and ref_stats["slots_ok"] is True
    for e in engines:  # two messages and an ACTION every tick, no ERROR, the runner exited cleanly
        assert e.frames_in >= 3 * TICKS + 1 and e.failure is None and e.errors == 0, (e.port, e.frames_in)
        assert e.stats is not None and e.stats["link"] == link
        if link == "uart":
            assert e.stats["fw_baud"] > 0
            # the UART was paced: emulated time covers each direction's bytes at 10 bit times of the baud
            assert e.stats["nanos"] >= max(e.stats["rx_bytes"], e.stats["tx_bytes"]) * 10e9 / L.UART0_BAUD
        else:
            assert e.stats["usb_connected_nanos"] > 0 and e.stats["usb_out_packets"] > TICKS
    assert stats["errors"] == ref_stats["errors"]
    moved = float(np.abs(ref.final - EpisodeServer(template, EVAL_SEED_BASE, 0, TICKS).positions()).max())
    assert moved > 0.05, moved  # the team does fly: the comparison is not between two starts
    assert d == 0.0  # int8 is integer arithmetic: the emulated RP2040s are bit-exact


# ---- late, early, repeated and out-of-order neighbour frames ------------------------------------------
NBRS = 8  # the emulated board's neighbours in the late-frames test


@pytest.fixture(scope="session")
def shipped_uart_image(n10_export):
    """The int8 n10 export as the UART image ships: no layer timeout given, so board_config.h takes
    link_timing.h's (LINK_UART0_LAYER_TIMEOUT_MS_E2), and uart_init at LINK_UART0_BAUD."""
    return _sdk_image(n10_export, None, "uart")


def _ring(team: int, seed: int = 3):
    """`team` robots 6 cm around robot 0 (everyone senses everyone): per robot (EPISODE, SENSE
    values without the tick)."""
    rng = np.random.default_rng(seed)
    ang = np.linspace(0, 2 * np.pi, team - 1, endpoint=False)
    pos = np.concatenate([[[0.0, 0.0]], 0.06 * np.stack([np.cos(ang), np.sin(ang)], 1)])
    th = rng.uniform(-np.pi, np.pi, team)
    z = rng.normal(0, 1, (team, 4))
    q = 0.045 * np.stack([np.arange(team), np.zeros(team)], 1)  # a line of points d apart

    def body(i, v):
        c, s = np.cos(th[i]), np.sin(th[i])
        return [float(c * v[0] + s * v[1]), float(-s * v[0] + c * v[1])]

    return [({"team_size": team, "id": i, "z": z[i].tolist(), "q": q[i].tolist()},
             {"vel_body": [0.0, 0.0], "nbr": [{"id": j, "rel_pos": body(i, pos[j] - pos[i]),
                                              "rel_heading": float(th[j] - th[i])}
                                             for j in range(team) if j != i]}) for i in range(team)]


def _team_tick(natives, sense):
    """Every native board's m0 and m1 of one tick, all messages on time: ([m0], [m1]) wire frames."""
    n = len(natives)
    m0 = [next(w for w in natives[i].feed(sense[i], 0) if P.frame_head(w)[2] == 0) for i in range(n)]
    m1 = []
    for i in range(n):
        out = [w for j in range(n) if j != i for w in natives[i].feed(m0[j], 0)]
        m1.append(next(w for w in out if P.frame_head(w)[0] == P.BY_NAME["NEIGHBOUR_MSG"].code))
    for i in range(n):  # finish the tick (the ACTIONs) so every native board waits for the next SENSE
        for j in range(n):
            if j != i:
                natives[i].feed(m1[j], 0)
    return m0, m1


def test_late_early_and_repeated_neighbour_frames_are_no_order_error(shipped_uart_image, n10_export):
    from swarmform.runtime.emulated import Rp2040Engine
    from swarmform.runtime.engine import open_engine

    export = n10_export("int8")
    team = _ring(NBRS + 1)
    # robots 1..8 (and a native twin of robot 0, for their layers) make the neighbours' real frames
    natives = [open_engine("native", export, i, 5000) for i in range(NBRS + 1)]
    for i, (ep, _) in enumerate(team):
        natives[i].feed(P.encode("EPISODE", ep), 0)
    # idle="wall": while the board waits for the host its clock runs on, so its own layer deadlines
    # pass as a real board's do; the bytes themselves are paced at the baud in emulated time
    eng = Rp2040Engine(shipped_uart_image, baud=L.UART0_BAUD, idle="wall", hello_timeout_s=HANG_GUARD_S,
                       trace=True)
    got: queue.Queue = queue.Queue()
    eng.attach(got.put)
    seen: list[tuple[str, dict]] = []
    batches: list[list[bytes]] = []  # every write to the board, in order

    def send(frames: list[bytes]) -> None:
        batches.append(frames)
        eng.feed(b"".join(frames), 0)

    def expect(kind: str, layer: int | None = None) -> dict:
        """Read the board's frames until its `kind` (of `layer`) comes; everything seen is kept."""
        while True:
            name, v = P.decode(got.get(timeout=HANG_GUARD_S))
            seen.append((name, v))
            if name == kind and (layer is None or v["layer"] == layer):
                return v

    old_m0 = None
    actions = []
    try:
        send([P.encode("EPISODE", team[0][0])])
        for t in range(1, 6):
            sense = [P.encode("SENSE", {"tick": t, **se}) for _, se in team]
            m0, m1 = _team_tick(natives, sense)
            nb0, nb1 = m0[1:], m1[1:]
            if t == 1:  # on time: each layer's frames right after the board's own message
                send([sense[0]])
                expect("NEIGHBOUR_MSG", 0)
                send(nb0)
                expect("NEIGHBOUR_MSG", 1)
                send(nb1)
            elif t == 2:  # layer 0 late: the board's layer-0 deadline passed (it sent m1) first
                old_m0 = nb0
                send([sense[0]])
                expect("NEIGHBOUR_MSG", 0)
                expect("NEIGHBOUR_MSG", 1)
                send(nb0)
                send(nb1)
            elif t == 3:  # both late: they come after the board's ACTION, while it waits for a SENSE
                send([sense[0]])
                actions.append(expect("ACTION"))
                send(nb0 + nb1)
                continue
            elif t == 4:  # early (before the SENSE), then again twice, an older tick's, reversed m1
                send(nb0)
                send([sense[0]])
                expect("NEIGHBOUR_MSG", 0)
                send(nb0 + old_m0)
                send(nb1[::-1])
            else:  # on time again, all at once
                send([sense[0], *nb0, *nb1])
            actions.append(expect("ACTION"))
    finally:
        eng.close()
    errors = [v for name, v in seen if name == "ERROR"]
    print(f"\nrp2040js UART0 at {L.UART0_BAUD}: {len(actions)} ACTIONs (ticks "
          f"{[a['tick'] for a in actions]}), {len(errors)} ERROR frames; stats {eng.stats}")
    assert not errors, [P.ERRORS[v["code"]][0] for v in errors]  # ORDER before board.c's cache
    assert [a["tick"] for a in actions] == [1, 2, 3, 4, 5], actions
    s = eng.stats
    assert s is not None and abs(s["fw_baud"] - L.UART0_BAUD) < L.UART0_BAUD * 0.01, s
    assert s["rxStalls"] == 0, s  # the RX interrupt kept the 32-byte FIFO from filling
    # real byte timing: within one write the frames' first bytes entered the FIFO one wire frame
    # apart (10 bit times a byte at the baud, in emulated time)
    rx = [float(ln.split()[2]) for ln in eng.stderr_text().splitlines() if ln.startswith("rx ")]
    frames = [f for b in batches for f in b]
    assert len(rx) == len(frames), (len(rx), len(frames))
    char_ns = 10e9 / L.UART0_BAUD
    i = 0
    for b in batches:
        for k in range(1, len(b)):
            gap = rx[i + k] - rx[i + k - 1]
            assert gap >= len(b[k - 1]) * char_ns * 0.999, (i + k, gap, len(b[k - 1]))
        i += len(b)
