"""firmware/ports/common/frame_route.c, what the esp32 and pico ports route through: a board's
outgoing NEIGHBOUR_MSG and SHAPE frames go to the radio one whole wire frame each, everything else to
serial byte for byte, each ACTION's (tick, u, w) to the motors; the radio receive queue is FIFO,
bounded and counts what it drops; only a valid NEIGHBOUR_MSG or SHAPE is taken from the air.  Frames come from
spec/protocol.py's encoder.  The shared port loop with a radio (port_io_t.frame_in, as the
esp32 port runs it) on the exported n10 policy: heard messages reach the board, its own m0 and m1
go by air, forged and corrupt radio frames never reach it, and the tick equals the same frames fed
straight to a board.  Also: the board ports include only core headers or SDK headers."""

from __future__ import annotations

import ctypes
import re
from pathlib import Path

import numpy as np
import pytest
from wire_messages import encode_message

from swarmform.spec import protocol as P

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
PORTS = REPO / "firmware" / "ports"
LOG = 8192


@pytest.fixture(scope="module")
def lib():
    from tools import require

    require("gcc")
    from swarmform.toolchain.host import CORE, compile_shared

    src = [CORE / n for n in ("protocol.c", "cobs.c", "crc16.c")]
    src += [PORTS / "common" / "frame_route.c", HERE / "native" / "host_route.c"]
    lib = ctypes.CDLL(str(compile_shared(src, [CORE, PORTS / "common"], "route")))
    for fn in ("host_route_serial", "host_route_radio", "host_rxq_pop"):
        getattr(lib, fn).restype = ctypes.c_size_t
    for fn in ("host_route_count", "host_rxq_dropped_full", "host_rxq_dropped_size"):
        getattr(lib, fn).restype = ctypes.c_uint32
    return lib


def msg(layer: int, tick: int = 7, sender: int = 2, hidden: int = 32, q16: bool = False) -> bytes:
    rng = np.random.default_rng(layer * 100 + sender)
    m = (rng.integers(-2000, 2000, hidden).tolist() if q16
         else rng.normal(size=hidden).astype(np.float32).tolist())
    extra = dict(z=[0.1, 0.2, 0.3, 0.4], v_body=[0.05, 0.0], slot=sender) if layer == 0 else {}
    payload = encode_message(layer, m, frac=10 if q16 else None, **extra)
    return P.encode("NEIGHBOUR_MSG", dict(tick=tick, layer=layer, sender=sender, payload=list(payload)))


HELLO = P.encode("HELLO", dict(board_id=5, fw_version=0x100, contract_version=1, model_hash=list(range(8))))
ACTION = P.encode("ACTION", dict(tick=7, u=0.25, w=-0.5))
ERROR = P.encode("ERROR", dict(code=4, about=3, detail=0xFFFF, count=1))
SHAPE = P.encode("SHAPE", dict(tick=7, sender=2, epoch=1, at=20, team_size=10, first=0,
                               pt=[[0.01, 0.02]] * 10))
SENSE = P.encode("SENSE", dict(tick=7, vel_body=[0.0, 0.0],
                               nbr=[dict(id=1, rel_pos=[0.3, 0.1], rel_heading=0.2)]))


def route(lib, wire: bytes, radio: bool = True, action: bool = True):
    lib.host_route_init(int(radio), int(action))
    lib.host_route_write(wire, ctypes.c_size_t(len(wire)))
    buf = (ctypes.c_uint8 * LOG)()
    serial = bytes(buf[:lib.host_route_serial(buf)])
    air = bytes(buf[:lib.host_route_radio(buf)])
    counts = [lib.host_route_count(i) for i in range(6)]
    return serial, air, counts


def test_messages_go_to_the_radio_the_rest_to_serial(lib):
    m0, m1 = msg(0), msg(1, q16=True)
    wire = HELLO + SHAPE + m0 + m1 + ACTION + ERROR
    serial, air, (n_serial, n_radio, n_action, sent, dropped, tick) = route(lib, wire)
    assert serial == HELLO + ACTION + ERROR  # order kept, byte for byte
    assert air == SHAPE + m0 + m1 and n_radio == sent == 3 and dropped == 0
    assert n_serial == 2  # HELLO before the broadcasts, then ACTION + ERROR as one run
    assert [P.decode(f)[0] for f in air.split(b"\x00")[:-1]] == ["SHAPE"] + ["NEIGHBOUR_MSG"] * 2
    assert len(m0) <= P.ESPNOW_MAX  # a hidden-32 layer-0 frame fits one ESP-NOW frame
    assert n_action == 1 and tick == 7
    uw = (ctypes.c_float * 2)()
    lib.host_route_last_action(uw)
    assert (uw[0], uw[1]) == (0.25, -0.5)


def test_without_a_radio_every_byte_goes_to_serial(lib):
    wire = HELLO + msg(0) + ACTION + msg(1) + b"\x11\x22"  # a tail without its delimiter, too
    serial, air, counts = route(lib, wire, radio=False, action=False)
    assert serial == wire and air == b"" and counts[1] == counts[2] == 0 and counts[0] == 1


def test_a_message_too_long_for_one_radio_frame_is_dropped_and_counted(lib):
    big = P.encode("NEIGHBOUR_MSG", dict(tick=1, layer=1, sender=3, payload=[1] * P.ESPNOW_MAX))
    assert len(big) > P.ESPNOW_MAX
    serial, air, counts = route(lib, big + ACTION)
    assert air == b"" and counts[4] == 1 and counts[3] == 0 and serial == ACTION


def test_a_corrupt_outgoing_frame_stays_on_serial(lib):
    bad = bytearray(msg(0))
    bad[5] ^= 0x40  # CRC no longer matches: not recognised, so not sent by air
    serial, air, counts = route(lib, bytes(bad) + ACTION)
    assert serial == bytes(bad) + ACTION and air == b"" and counts[2] == 1


def test_the_receive_queue_is_fifo_bounded_and_counts_its_drops(lib):
    lib.host_rxq_init()
    slots = lib.host_rxq_slots()
    frames = [msg(i % 2, tick=i) for i in range(slots + 3)]
    took = [lib.host_rxq_push(f, ctypes.c_size_t(len(f))) for f in frames]
    assert took == [1] * slots + [0] * 3 and lib.host_rxq_dropped_full() == 3
    assert lib.host_rxq_push(b"", ctypes.c_size_t(0)) == 0
    assert lib.host_rxq_push(b"\x01" * 251, ctypes.c_size_t(251)) == 0 and lib.host_rxq_dropped_size() == 2
    out = (ctypes.c_uint8 * P.ESPNOW_MAX)()
    got = []
    for _ in range(slots + 1):
        n = lib.host_rxq_pop(out, ctypes.c_size_t(len(out)))
        got.append(bytes(out[:n]))
    assert got[:slots] == frames[:slots] and got[slots] == b""
    lib.host_rxq_push(frames[0], ctypes.c_size_t(len(frames[0])))  # wraps around the ring
    assert lib.host_rxq_pop(out, ctypes.c_size_t(len(out))) == len(frames[0])
    assert bytes(out[:len(frames[0])]) == frames[0]


def test_only_a_valid_neighbour_message_is_taken_from_the_air(lib):
    def ok(w: bytes) -> int:
        return lib.host_radio_check(w, ctypes.c_size_t(len(w)))

    assert ok(msg(0)) == 1 and ok(msg(1, q16=True)) == 1 and ok(msg(1)[:-1]) == 1  # delimiter optional
    assert ok(SHAPE) == 1  # a formation switch's relay
    for w in (SENSE, P.encode("EPISODE", dict(team_size=2, id=0, z=[0.0] * 4, q=[0.0, 0.5])),
              ACTION, HELLO, b"", b"\x00"):
        assert ok(w) == 0
    bad = bytearray(msg(0))
    bad[9] ^= 0x01
    assert ok(bytes(bad)) == 0


def test_a_radio_callback_queues_only_the_senders_its_sense_listed(lib):
    """route_radio_wanted: on a shared channel a board hears the room; its queue takes a neighbour
    message only from an id of its last SENSE list, and every SHAPE and HANDSHAKE; nothing that is
    not a frame (hil_sim/channel.py's receive queue counts only those)."""
    listen = (ctypes.c_uint8 * ((P.TEAM_MAX + 7) // 8))()
    ids = (ctypes.c_uint8 * 3)(2, 9, 200)
    lib.route_listen_set(listen, ids, 3)

    def wanted(w: bytes) -> int:
        return lib.route_radio_wanted(listen, w, ctypes.c_size_t(len(w)))

    assert wanted(msg(0, sender=2)) == 1 and wanted(msg(1, sender=200)) == 1
    assert wanted(msg(0, sender=9)[:-1]) == 1  # delimiter optional
    assert wanted(msg(0, sender=3)) == 0 and wanted(msg(1, sender=201)) == 0
    chunk = P.encode("HANDSHAKE", dict(round=1, sender=77, team_size=100, flags=0, claim=P.NO_CLAIM, first=0,
                                       code=[]))
    assert wanted(SHAPE) == 1 and wanted(chunk) == 1
    assert wanted(b"") == 0 and wanted(b"\x00") == 0 and wanted(b"\x03\x01") == 0
    lib.route_listen_set(listen, ids, 0)
    assert wanted(msg(0, sender=2)) == 0


# ---- the board ports' includes: core/common headers, their own, or a known SDK header ----------
SDK_HEADERS = {
    "pico": {"pico/stdlib.h", "pico/multicore.h", "pico/stdio.h", "pico/stdio_usb.h", "hardware/pwm.h",
             "hardware/gpio.h", "hardware/uart.h"},
    "esp32": {"freertos/FreeRTOS.h", "freertos/task.h", "driver/uart.h", "driver/ledc.h", "driver/gpio.h",
              "driver/usb_serial_jtag.h", "esp_timer.h", "esp_wifi.h", "esp_now.h", "esp_netif.h",
              "esp_event.h", "esp_err.h", "esp_idf_version.h", "esp_mac.h", "esp_log.h", "nvs_flash.h",
              "sdkconfig.h"},
}
LIBC = {"stdint.h", "stddef.h", "string.h", "stdio.h", "math.h", "stdbool.h"}


@pytest.mark.parametrize("port", ["pico", "esp32"])
def test_port_sources_include_only_known_headers(port):
    root = PORTS / port
    srcs = [*root.rglob("*.c"), *root.rglob("*.h")]
    assert srcs, f"no sources under {root}"
    local = {p.name for p in [*(REPO / "firmware" / "core").rglob("*.h"), *(PORTS / "common").glob("*.h"),
                              *root.rglob("*.h")]} | {"policy_model.h"}
    for src in srcs:
        for inc in re.findall(r'^\s*#\s*include\s*[<"]([^">]+)[">]', src.read_text(), re.M):
            assert inc in local | LIBC | SDK_HEADERS[port], f"{src.relative_to(REPO)}: unknown header {inc}"


def test_the_wire_limits_the_ports_rely_on():
    """One radio frame holds the largest layer-0 message frame (hidden 44), as PROTOCOL.md says."""
    payload = encode_message(0, [0.0] * P.MSG_MAX_ELEMS, z=[0.0] * 4, v_body=[0.0, 0.0], slot=0)
    wire = P.encode("NEIGHBOUR_MSG", dict(tick=0, layer=0, sender=0, payload=list(payload)))
    assert len(wire) <= P.ESPNOW_MAX < P.WIRE_MAX


# ---- the port loop with a radio (what the esp32 port runs), on a real exported policy ---------
@pytest.fixture(scope="module")
def loop_lib(n10_export):
    from tools import require

    require("gcc")
    from swarmform.toolchain.host import CORE, board_sources, compile_shared

    d = n10_export("f32")
    src = [*board_sources(d), PORTS / "common" / "frame_route.c", HERE / "native" / "host_radio_loop.c",
           HERE / "native" / "host_board.c"]
    lib = ctypes.CDLL(str(compile_shared(src, [CORE, PORTS / "common", d], "radio_loop")))
    for fn in ("host_loop_serial", "host_loop_radio_out", "host_board_frame"):
        getattr(lib, fn).restype = ctypes.c_size_t
    for fn in ("host_loop_rejected", "host_loop_actions", "host_loop_errors"):
        getattr(lib, fn).restype = ctypes.c_uint32
    return lib


def frames(raw: bytes) -> list[bytes]:
    return [f + b"\x00" for f in raw.split(b"\x00")[:-1]]


def test_radio_messages_reach_the_board_and_its_own_go_by_air(loop_lib):
    lib = loop_lib
    episode = P.encode("EPISODE", dict(team_size=3, id=0, z=[0.1, -0.2, 0.3, 0.0], q=[0.0, 0.05]))
    sense = P.encode("SENSE", dict(tick=1, vel_body=[0.01, 0.0], nbr=[
        dict(id=1, rel_pos=[0.05, 0.01], rel_heading=0.1),
        dict(id=2, rel_pos=[-0.02, 0.06], rel_heading=-0.3)]))
    heard = [msg(0, tick=1, sender=1), msg(0, tick=1, sender=2), msg(1, tick=1, sender=1),
             msg(1, tick=1, sender=2)]
    forged = SENSE  # a SENSE by air must never reach the board
    corrupt = bytearray(heard[0])
    corrupt[12] ^= 0x08
    lib.host_loop_init()
    for w in (heard[0], forged, heard[1], bytes(corrupt), heard[2], heard[3]):
        assert lib.host_loop_radio(w, ctypes.c_size_t(len(w))) == 1
    script = episode + sense
    lib.host_loop_run(ctypes.c_uint32(9), ctypes.c_uint32(10_000), script, ctypes.c_size_t(len(script)))
    buf = (ctypes.c_uint8 * LOG)()
    serial = frames(bytes(buf[:lib.host_loop_serial(buf)]))
    air = frames(bytes(buf[:lib.host_loop_radio_out(buf)]))
    assert [P.decode(f)[0] for f in serial] == ["HELLO", "ACTION"]  # no ERROR: the forged ones never got in
    assert lib.host_loop_rejected() == 2 and lib.host_loop_errors() == 0
    sent = [P.decode(f)[1] for f in air]
    assert [(v["layer"], v["sender"], v["tick"]) for v in sent] == [(0, 0, 1), (1, 0, 1)]
    action = P.decode(serial[1])[1]
    uw = (ctypes.c_float * 2)()
    lib.host_loop_uw(uw)
    assert lib.host_loop_actions() == 1
    assert (uw[0], uw[1]) == (np.float32(action["u"]), np.float32(action["w"]))

    # the same frames straight into a board (tests/native/host_board.c): the same m0, m1 and action
    lib.host_board_init(ctypes.c_uint32(9), ctypes.c_uint32(10_000))
    out = (ctypes.c_uint8 * 4096)()
    direct = b""
    for w in (episode, sense, *heard):
        n = lib.host_board_frame(w, ctypes.c_size_t(len(w)), ctypes.c_uint32(0), out,
                                 ctypes.c_size_t(len(out)))
        direct += bytes(out[:n])
    assert frames(direct) == [*air, serial[1]]


# ---- the SDK ports' configure-time policy check (ports/common/swarmform_policy.cmake) ---------
def _configure(tmp_path, policy: Path, chip: str, target: str, fpu: str):
    import subprocess

    from tools import require

    script = tmp_path / "check.cmake"
    script.write_text(f'include("{PORTS / "common" / "swarmform_policy.cmake"}")\n'
                      f'swarmform_policy("{policy}" "{chip}" {target} {fpu})\n'
                      'message(STATUS "scheme=${SWARMFORM_SCHEME}")\n')
    res = subprocess.run([require("cmake"), "-P", str(script)], capture_output=True, text=True)
    return res.returncode, res.stdout + res.stderr


def test_a_chip_without_an_fpu_refuses_a_float_export(tmp_path, n10_export):
    rc, out = _configure(tmp_path, n10_export("f32"), "RP2040", "rp2040", "OFF")
    assert rc != 0 and "'f32' export" in out and "no FPU" in out and "--quant int8 --target rp2040" in out
    rc, out = _configure(tmp_path, n10_export("int8"), "RP2040", "rp2040", "OFF")
    assert rc == 0 and "scheme=int8" in out and "Warning" not in out
    rc, out = _configure(tmp_path, n10_export("f32"), "ESP32", "esp32", "ON")  # exported for host
    assert rc == 0 and "scheme=f32" in out and "exported for 'host'" in out
    rc, out = _configure(tmp_path, tmp_path / "nowhere", "ESP32-C3", "esp32c3", "OFF")
    assert rc != 0 and "holds no policy_contract.h, policy_model.h/.c" in out and "--target esp32c3" in out
