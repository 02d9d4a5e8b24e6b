"""spec/link_timing.py: the board links' timing, computed once from the wire format, and the files
generated from it (firmware/ports/common/link_timing.h, the esp32 Kconfig defaults) that the ports
build with.  Pure arithmetic and text: no compiler needed."""

from __future__ import annotations

import re

import pytest
from wire_messages import encode_message

from swarmform.firmware import PORTS
from swarmform.firmware import ROOT as FIRMWARE
from swarmform.hil_sim.radio import RadioConfig
from swarmform.spec import link_timing as L
from swarmform.spec import protocol as P
from swarmform.spec.features import HIDDEN, K_MAX
from swarmform.spec.limits import SENSE_MAX


# ---- the generated files ------------------------------------------------------------------------------
def test_a_stale_kconfig_block_is_caught_and_the_rest_kept():
    text = (FIRMWARE / L.KCONFIG).read_text()
    stale = text.replace(f"    default {L.timing(L.UART0).timeout_ms} if SWARMFORM_LINK_UART0",
                         "    default 20 if SWARMFORM_LINK_UART0")
    assert stale != text and L.kconfig(stale) == text
    with pytest.raises(ValueError, match="generated"):
        L.kconfig(text.replace(L.KCONFIG_END, ""))


# ---- wire sizes ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("elem", L.ELEM_BYTES)
@pytest.mark.parametrize("layer", [0, 1])
def test_a_message_takes_the_wire_bytes_the_timing_assumes(layer, elem):
    h = HIDDEN
    m = [12345] * h if elem == 2 else [0.5] * h
    extra = {"z": [0.1, -0.2, 0.3, -0.4], "v_body": [0.01, 0.0], "slot": 3} if layer == 0 else {}
    payload = encode_message(layer, m, frac=10 if elem == 2 else None, **extra)
    assert len(payload) == L.message_payload_bytes(layer, h, elem)
    wire = P.encode("NEIGHBOUR_MSG", {"tick": 7, "layer": layer, "sender": 2, "payload": list(payload)})
    assert len(wire) == L.message_wire_bytes(layer, h, elem)  # under 254 bytes COBS adds one byte
    assert (L.message_wire_bytes(0, 32, 2), L.message_wire_bytes(1, 32, 2)) == (132, 80)


def test_sense_and_action_take_at_most_the_bytes_the_timing_assumes():
    nbr = [{"id": k, "rel_pos": [0.1, -0.1], "rel_heading": 0.5} for k in range(SENSE_MAX)]
    sense = P.encode("SENSE", {"tick": 1, "vel_body": [0.0, 0.01], "nbr": nbr})
    assert L.sense_wire_bytes() - 2 <= len(sense) <= L.sense_wire_bytes()  # COBS's worst case
    assert len(P.encode("ACTION", {"tick": 1, "u": 0.5, "w": -0.5})) <= L.action_wire_bytes()


# ---- the links ----------------------------------------------------------------------------------------
def test_uart0_at_921600_carries_a_layer_of_k_max_messages_in_the_tick():
    """Contract v3's layer-0 message carries the placement (25 bytes more) and protocol v3's the shape
    epoch and the blocked flag (2 more): at 16 neighbours the layer timeout covers layer 0 with 1.40x
    instead of 1.5x; the tick still fits its 100 ms."""
    t = L.timing(L.UART0, 2)
    assert t.k == K_MAX == 16
    wire_ms = K_MAX * L.message_wire_bytes(0) * L.UART_BITS_PER_BYTE / L.UART0_BAUD * 1000
    assert t.layer_ms[0] == pytest.approx(L.UART0.latency_ms + wire_ms)
    assert 22.9 < wire_ms < 23.0  # 16 x 132 bytes x 10 bits at 921600
    assert t.timeout_ms >= 1.39 * max(t.layer_ms) and t.margin >= 1.39
    assert t.sense_ms + 2 * t.timeout_ms + t.compute_ms + t.action_ms == pytest.approx(t.tick_ms)
    assert t.tick_ms <= L.TICK_MS
    # the old 115200: one layer alone takes longer than the tick
    slow = L.Link("slow", "SLOW", "UART0 115200", 11520.0, L.UART0.latency_ms)
    assert slow.frames_per_layer(K_MAX) * slow.frame_ms(L.message_wire_bytes(0)) > L.TICK_MS
    assert not L.timing(slow, 2).fits


def test_921600_is_made_within_one_percent_by_both_chips():
    assert abs(L.baud_error(L.CLK_SYS_HZ, L.UART0_BAUD, 6, 16)) < 0.01  # RP2040 PL011, 1/64 divider
    assert abs(L.baud_error(L.ESP32_APB_HZ, L.UART0_BAUD, 4, 1)) < 0.01  # ESP32 UART, 1/16 divider


def test_usb_cdc_and_espnow_figures():
    usb = L.timing(L.USB_CDC, 2)
    assert usb.fits and usb.timeout_ms < L.timing(L.UART0, 2).timeout_ms
    for e in L.ELEM_BYTES:  # ESP-NOW at 1 Mbit/s: its timeout is cut to what the tick leaves
        t = L.timing(L.ESPNOW, e)
        assert t.tick_ms <= L.TICK_MS and not t.fits and t.margin < L.MARGIN
        assert L.ESPNOW.frames_per_layer(K_MAX) == K_MAX + 1  # own frame shares the channel
    per = L.ESPNOW.frame_ms(105)  # DIFS + backoff + preamble + (43 + 105) bytes at 1 Mbit/s
    assert per == pytest.approx((50 + 310 + 192 + 148 * 8) / 1000)


def test_every_timeout_leaves_two_layers_inside_the_tick():
    for link in L.LINKS:
        for e in L.ELEM_BYTES:
            t = L.timing(link, e)
            assert 1 <= t.timeout_ms and t.tick_ms <= L.TICK_MS, (link.name, e, t)


@pytest.mark.parametrize("elem", [2, 4])
def test_the_receive_buffer_holds_a_tick_of_input(elem):
    n = L.rx_buffer_bytes(elem)
    need = L.sense_wire_bytes() + K_MAX * sum(L.message_wire_bytes(layer, 32, elem) for layer in (0, 1))
    assert n >= need and n & (n - 1) == 0 and n < 2 * need
    assert L.rx_buffer_bytes(2) == 4096  # the int8 image's ring: the RP2040 16 KB static budget


def test_the_free_running_layer_timeout_is_the_batched_worlds_window():
    assert L.free_layer_timeout_ms(10.0) == round(RadioConfig().window * 100) == 25
    assert 2 * L.free_layer_timeout_ms(10.0) + L.compute_ms() < L.TICK_MS


# ---- the ports use it ---------------------------------------------------------------------------------
def test_the_ports_take_their_baud_and_timeouts_from_the_header():
    pico_cfg = (PORTS / "pico" / "board_config.h").read_text()
    pico_main = (PORTS / "pico" / "main.c").read_text()
    assert '#include "link_timing.h"' in pico_cfg and "#define LINK_UART_BAUD LINK_UART0_BAUD" in pico_cfg
    assert "uart_init(uart0, LINK_UART_BAUD)" in pico_main
    assert "SWARMFORM_LAYER_TIMEOUT_MS LINK_UART0_LAYER_TIMEOUT_MS" in pico_cfg
    assert "SWARMFORM_LAYER_TIMEOUT_MS LINK_USB_CDC_LAYER_TIMEOUT_MS" in pico_cfg
    assert not re.search(r"\b115200\b", pico_cfg + pico_main)
    esp = (PORTS / "esp32" / "main" / "main.c").read_text()
    assert "cfg.baud_rate = LINK_UART0_BAUD" in esp and "LINK_RX_BUFFER_BYTES" in esp
    for port in ("qemu", "sifive"):  # emulated UARTs: long timeouts, and the reason written down
        text = (PORTS / port / "main.c").read_text()
        assert "QEMU_LAYER_TIMEOUT_MS 5000u" in text and "link_timing.h" in text


def test_the_emulated_rp2040_paces_the_link_at_the_ports_baud():
    from swarmform.runtime.emulated import LINK_BAUD

    assert LINK_BAUD == L.UART0_BAUD
