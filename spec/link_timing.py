"""Link timing, computed once: how long a layer of neighbour messages takes on each board link, the
layer timeout that covers it, and whether a whole tick fits the control period.

    python -m swarmform.spec.link_timing    # print the table

Generated from here by `python -m swarmform.generated` (tests/test_generated.py checks the committed
files equal the generated ones):
  firmware/ports/common/link_timing.h         the ports' baud rate, RX buffer and layer timeouts
  firmware/ports/esp32/main/Kconfig.projbuild  its SWARMFORM_LAYER_TIMEOUT_MS defaults (one block)

The links (a board's host link carries SENSE in and HELLO / ACTION / ERROR out; neighbour messages
come in on it too unless the board has a radio):

  uart0    UART0 of the pico and esp32 ports, 921600 8N1: 10 bits a byte, 92,160 bytes/s.  921600
           is the highest of the standard rates every usual host adapter takes (CP2102, CH340,
           FT232R; esptool's fast rate) and both chips make it almost exactly: the RP2040's PL011 at
           clk_peri = 125 MHz divides by 8 + 31/64 (920,810 baud, -0.09 %), the ESP32's UART at its
           80 MHz APB clock by 86 + 13/16 (921,526 baud, -0.01 %); both within 1 %
           (`baud_error`).  At 115200 one layer of K_MAX messages takes 146 ms: more than a tick.
           Latency: the host's USB-UART adapter holds what it receives for up to a USB frame each
           way (FTDI: with its latency timer set to 1 ms, not the 16 ms default), 2 ms, plus the
           host's relay (bridge -> Zenoh -> the world's radio -> bridge), allowed 3 ms: 5 ms.
  usb_cdc  the pico port's USB CDC (and the ESP32-C3's USB-Serial-JTAG): full-speed USB has no
           baud rate (the CDC line coding's baud is ignored by the device).  Full-speed bulk
           carries at most 19 packets of 64 bytes in a 1 ms frame (1.216 MB/s) alone on the bus;
           assumed here: 8 packets a frame, 512,000 bytes/s, under half that ceiling, because the
           host controller shares its frames with other devices and interrupt/isochronous traffic
           and TinyUSB re-arms the OUT endpoint only once the port loop has drained its 256-byte
           RX FIFO (a NAK, never a loss).  Latency 1 ms frame each way plus the host's 3 ms: 5 ms.
  espnow   the esp32 port's ESP-NOW broadcasts (neighbour messages only; SENSE still comes over
           uart0): airtime, not a byte rate.  ESP-NOW's default PHY rate is 1 Mbit/s (802.11b
           DSSS); a broadcast is not acknowledged; each frame costs DIFS 50 us + the mean backoff
           (CWmin 31: 15.5 slots of 20 us) + the long PLCP preamble and header 192 us + (43 bytes of
           MAC header, action-frame and vendor-element fields and FCS + the wire frame) x 8 us.  A
           layer puts K_MAX + 1 frames on one channel (the board's and its neighbours'), so one
           collision domain of K_MAX + 1 boards is assumed.  Latency 1 ms (the Wi-Fi task's queue
           to the loop's 1 ms read slice).

Per link and message size (`Timing`): layer L takes latency + K_MAX x the layer-L NEIGHBOUR_MSG wire
frame on the link (serial: bytes / rate; espnow: airtime); the layer timeout is MARGIN x the longer
layer (layer 0, which also carries z, v_body and the slot), rounded up to a millisecond.  The tick
needs SENSE (SENSE_MAX neighbours listed) + 2 layer timeouts + the board's compute + its ACTION out
within the control period; the compute is bench/firmware.py's RP2040 board tick at K = 16 (1,258,801
rp2040js cycles at 125 MHz, 10.1 ms, firmware/ports/pico/README.md) times the same MARGIN, since
rp2040js counts no flash wait states or XIP misses (a lower bound).  Where 2 timeouts do not fit at
MARGIN the timeout is cut to the longest that fits and `Timing.margin` says what margin that leaves:
a message that misses it is not lost, the board uses it at its next tick with age 1 (firmware/core/
board.c keeps each neighbour's newest message up to A_MAX ticks).

The design point is the shipped models' hidden size, 32 (`spec.features.HIDDEN`), in both message
encodings: 2 bytes an element (Q16: the int8 scheme, the RP2040's and the ESP32-C3's) and 4 (f32:
the f32 and w8a32 schemes).  The header picks by the export's POLICY_MSG_ELEM_BYTES.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from . import protocol as P
from .features import HIDDEN, K_MAX
from .limits import SENSE_MAX
from .world import DEFAULT

TICK_MS = DEFAULT.dt * 1000.0  # the control period, 100 ms
MARGIN = 1.5  # every layer timeout is at least this x its layer's time on the link
ELEM_BYTES = (2, 4)  # message element sizes: Q16 (int8 scheme), f32 (f32, w8a32)

UART0_BAUD = 921600
UART_BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
USB_CDC_BYTES_PER_S = 8 * 64 * 1000  # 8 bulk packets of 64 bytes per 1 ms full-speed frame
HOST_RELAY_MS = 3.0  # the host's relay of a neighbour message (an allowance, not a measurement)

ESPNOW_PHY_BPS = 1_000_000  # ESP-NOW's default rate, 802.11b DSSS
ESPNOW_FRAME_OVERHEAD_BYTES = 43  # MAC header 24, category 1, OUI 3, random 4, vendor element 7, FCS 4
ESPNOW_PLCP_US = 192.0  # long preamble 144 us + PLCP header 48 us, at 1 Mbit/s
ESPNOW_DIFS_US = 50.0  # SIFS 10 + 2 slots of 20 us
ESPNOW_MEAN_BACKOFF_US = 15.5 * 20.0  # CWmin 31: 15.5 slots on average

# bench/firmware.py: the RP2040's whole board tick at K = 16, int8, code in flash, in rp2040js cycles
BOARD_TICK_CYCLES_K16 = 1_258_801
CLK_SYS_HZ = 125_000_000  # the Pico SDK's default clk_sys (and clk_peri) on the RP2040
ESP32_APB_HZ = 80_000_000  # the ESP32's and ESP32-C3's UART source clock (APB)

# --clock free (runtime/run.py): each board's layer waits this long.  The batched world's model of
# free clocks waits hil_sim.radio.RadioConfig.window = 0.25 of a tick (25 ms at 10 Hz); the runtime
# uses the same figure so that both worlds close a layer alike.  2 x 25 ms + the compute fit a tick.
FREE_WINDOW = 0.25
# A free-running board's phase lock (runtime/board_clock.py BoardClock): each tick it moves its next
# tick by this fraction of the mean offset of the layer-0 messages it heard since its last one.
# docs/free-running.md: 0.7 was the best of 0.15, 0.3, 0.4, 0.7 and 1.0 at N = 10 (1.0 overshoots).
CLOCK_SYNC = 0.7
# The emulated world's physics steps a period in free-running time (`swarmform run --clock free`,
# runtime/free_local.py; hil_sim/server.py EpisodeServer): a board senses the world within a tenth
# of a period of its own tick, and an ACTION applies from the step it lands in, as the board's
# odometry counts it (firmware/core/board.h, EPISODE_FREE).  docs/free-running.md: 4 was as good as
# 10 with the phase lock (match_d 0.011 and 0.012 d), 1 far worse; 10 costs about 3x one step a
# period in emulation time.
FREE_SUBSTEPS = 10
#: the slot handshake's step in the in-process relay and its batched twin (runtime/handshake_relay.py,
#: trainer/handshake.py): one radio hop, each step's chunks delivered at the next; well above a
#: chunk's airtime on ESP-NOW (about 2.5 ms for 249 B at 1 Mbit/s)
HANDSHAKE_STEP_MS = 10


def free_layer_timeout_ms(rate: float) -> int:
    """The board's layer timeout in a free-running run at `rate` Hz: FREE_WINDOW of its period."""
    return max(1, int(round(FREE_WINDOW * 1000.0 / rate)))


# ---- wire sizes ---------------------------------------------------------------------------------
def message_payload_bytes(layer: int, hidden: int, elem_bytes: int) -> int:
    """A NEIGHBOUR_MSG payload: the message head, `hidden` elements, and on layer 0 z, v_body, slot."""
    return P.MSG_HEAD_LEN + elem_bytes * hidden + (P.MSG0_EXTRA_LEN if layer == 0 else 0)


def _wire(fixed_and_records: int) -> int:
    return P.wire_len_max(P.HEADER_LEN + fixed_and_records + P.CRC_LEN)


def message_wire_bytes(layer: int, hidden: int = HIDDEN, elem_bytes: int = 2) -> int:
    """Wire bytes of one layer-`layer` NEIGHBOUR_MSG: COBS(body) + 0x00, at most (COBS's worst case)."""
    return _wire(P.BY_NAME["NEIGHBOUR_MSG"].fixed_len + message_payload_bytes(layer, hidden, elem_bytes))


def sense_wire_bytes(n_nbr: int = SENSE_MAX) -> int:
    fr = P.BY_NAME["SENSE"]
    return _wire(fr.fixed_len + fr.record_len * n_nbr)


def action_wire_bytes() -> int:
    return _wire(P.BY_NAME["ACTION"].fixed_len)


def rx_buffer_bytes(elem: int) -> int:
    """A tick's input on the host link at most (SENSE_MAX listed, K_MAX neighbours' two messages of
    `elem`-byte elements), rounded up to a power of two: the pico port's UART0 receive ring and the
    esp32 port's UART driver buffer, so a board that computes while its neighbours' messages arrive
    loses no byte (the RP2040's RX FIFO alone holds 32 bytes: 0.35 ms at 921600).  By message size,
    because the int8 image must fit the RP2040's 16 KB static RAM budget (4 KB, not f32's 8 KB)."""
    messages = sum(message_wire_bytes(layer, HIDDEN, elem) for layer in (0, 1))
    need = sense_wire_bytes() + K_MAX * messages
    return 1 << (need - 1).bit_length()


# ---- the links ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Link:
    name: str
    macro: str  # the header's prefix: LINK_<macro>_...
    doc: str
    bytes_per_s: float = 0.0  # serial links
    latency_ms: float = 0.0  # fixed part of a layer: adapters, USB frames, the host's relay
    radio: bool = False  # airtime on a shared channel (espnow) instead of a byte rate

    def frame_ms(self, wire_bytes: int) -> float:
        """One frame on the link: its bytes at the rate, or its airtime with channel access."""
        if self.radio:
            us = (ESPNOW_DIFS_US + ESPNOW_MEAN_BACKOFF_US + ESPNOW_PLCP_US
                  + (ESPNOW_FRAME_OVERHEAD_BYTES + wire_bytes) * 8e6 / ESPNOW_PHY_BPS)
            return us / 1000.0
        return wire_bytes * 1000.0 / self.bytes_per_s

    def frames_per_layer(self, k: int) -> int:
        """Frames one layer puts on the link: the K neighbours' (serial: into this board) or, on a
        shared channel, also this board's own."""
        return k + 1 if self.radio else k


UART0 = Link("uart0", "UART0", f"UART0, {UART0_BAUD} 8N1", UART0_BAUD / UART_BITS_PER_BYTE,
             2.0 + HOST_RELAY_MS)
USB_CDC = Link("usb_cdc", "USB_CDC", "USB CDC, full speed", USB_CDC_BYTES_PER_S, 2.0 + HOST_RELAY_MS)
ESPNOW = Link("espnow", "ESPNOW", "ESP-NOW broadcast, 1 Mbit/s", latency_ms=1.0, radio=True)
LINKS = (UART0, USB_CDC, ESPNOW)


@dataclass(frozen=True)
class Timing:
    """One link at one message size: what a layer takes, its timeout, and the tick's budget."""

    link: Link
    elem_bytes: int
    hidden: int
    k: int
    layer_ms: tuple[float, float]  # layers 0 and 1: latency + the K_MAX frames on the link
    timeout_ms: int  # the board's layer timeout
    margin: float  # timeout / the longer layer: MARGIN, or less where the tick could not hold it
    sense_ms: float  # SENSE (SENSE_MAX listed) on the host link
    compute_ms: float  # the board's own work in a tick, MARGIN included
    action_ms: float
    tick_ms: float  # sense + 2 timeouts + compute + action

    @property
    def fits(self) -> bool:
        """Two layers at MARGIN plus the rest of the tick fit the control period."""
        return self.margin >= MARGIN and self.tick_ms <= TICK_MS


def compute_ms() -> float:
    return MARGIN * BOARD_TICK_CYCLES_K16 * 1000.0 / CLK_SYS_HZ


def timing(link: Link, elem_bytes: int = 2, hidden: int = HIDDEN, k: int | None = None) -> Timing:
    k = K_MAX if k is None else k
    frames = link.frames_per_layer(k)
    layer = tuple(link.latency_ms + frames * link.frame_ms(message_wire_bytes(ly, hidden, elem_bytes))
                  for ly in (0, 1))
    host = UART0 if link.radio else link  # SENSE and ACTION travel on the host link
    sense, action, comp = host.frame_ms(sense_wire_bytes()), host.frame_ms(action_wire_bytes()), compute_ms()
    timeout = math.ceil(MARGIN * max(layer) - 1e-9)
    room = math.floor((TICK_MS - sense - comp - action) / 2)
    timeout = max(1, min(timeout, room))
    return Timing(link, elem_bytes, hidden, k, layer, timeout, timeout / max(layer), sense, comp, action,
                  sense + 2 * timeout + comp + action)


def baud_error(clock_hz: float, baud: float, frac_bits: int, oversample: int) -> float:
    """Relative error of the baud a UART makes from `clock_hz` with a divider of `frac_bits`
    fraction bits: PL011 (RP2040) clock / (16 x div), div in 1/64ths; ESP32: clock / div in 1/16ths."""
    div = clock_hz / (oversample * baud)
    q = round(div * (1 << frac_bits)) / (1 << frac_bits)
    return clock_hz / (oversample * q) / baud - 1.0


# ---- generated files ----------------------------------------------------------------------------
COMMAND = "python -m swarmform.generated"
HEADER = Path("ports") / "common" / "link_timing.h"  # under the firmware folder
KCONFIG = Path("ports") / "esp32" / "main" / "Kconfig.projbuild"


def _d(name: str, value, doc: str = "") -> str:
    return f"#define {name} {value}" + (f" /* {doc} */" if doc else "")


def header() -> str:
    k = K_MAX
    L = ["/*",
         f" * link_timing.h - GENERATED by `{COMMAND}` from spec/link_timing.py; do not edit.",
         " * The board links' rates and the layer timeouts that cover a layer of K_MAX neighbours'",
         f" * messages (hidden {HIDDEN}) with a margin of {MARGIN:g}x, and whether two layers + the",
         f" * board's compute fit the {TICK_MS:.0f} ms tick (spec/link_timing.py says how each figure",
         " * is made).",
         " * Include policy_model.h first: its POLICY_MSG_ELEM_BYTES picks the unsuffixed defaults.",
         " */",
         "#ifndef LINK_TIMING_H", "#define LINK_TIMING_H", "",
         _d("LINK_TICK_MS", f"{TICK_MS:.0f}u", "the control period"),
         _d("LINK_K_MAX", f"{k}u", "neighbours a board processes (spec/features.py K_MAX)"),
         _d("LINK_HIDDEN", f"{HIDDEN}u", "the message length the figures are for"),
         _d("LINK_MARGIN_PERCENT", f"{round(MARGIN * 100)}u", "layer timeout / layer time, at least"),
         _d("LINK_UART0_BAUD", f"{UART0_BAUD}u", "UART0 of the pico and esp32 ports, 8N1"),
         _d("LINK_USB_CDC_BYTES_PER_S", f"{USB_CDC_BYTES_PER_S}u", "assumed full-speed CDC throughput"),
         *[_d(f"LINK_RX_BUFFER_BYTES_E{e}", f"{rx_buffer_bytes(e)}u",
              f"a tick's host-link input at most ({'Q16' if e == 2 else 'f32'} messages), a power of two")
           for e in ELEM_BYTES], ""]
    for link in LINKS:
        for e in ELEM_BYTES:
            t = timing(link, e)
            tag = f"LINK_{link.macro}"
            enc = "Q16" if e == 2 else "f32"
            L += [f"/* {link.doc}, {enc} messages: layer 0 {t.layer_ms[0]:.2f} ms, layer 1 "
                  f"{t.layer_ms[1]:.2f} ms; tick {t.tick_ms:.1f} ms; margin {t.margin:.2f} */",
                  _d(f"{tag}_LAYER_US_E{e}", f"{round(t.layer_ms[0] * 1000)}u", "layer 0 on the link"),
                  _d(f"{tag}_LAYER_TIMEOUT_MS_E{e}", f"{t.timeout_ms}u"),
                  _d(f"{tag}_TICK_FITS_E{e}", int(t.fits),
                     "two layers at the margin + compute fit the tick" if t.fits else
                     "does not fit at the margin: the timeout is cut to what fits")]
    L += ["", "/* the defaults for the export's message size */",
          "#if defined(POLICY_MSG_ELEM_BYTES) && POLICY_MSG_ELEM_BYTES == 4"]
    pick = lambda e: [_d(f"LINK_{x.macro}_LAYER_TIMEOUT_MS", f"LINK_{x.macro}_LAYER_TIMEOUT_MS_E{e}")
                      for x in LINKS]
    L += [*pick(4), _d("LINK_RX_BUFFER_BYTES", "LINK_RX_BUFFER_BYTES_E4"), "#else", *pick(2),
          _d("LINK_RX_BUFFER_BYTES", "LINK_RX_BUFFER_BYTES_E2")]
    L += ["#endif", "", "#endif /* LINK_TIMING_H */", ""]
    return "\n".join(L)


KCONFIG_BEGIN = f"    # generated: link_timing by `{COMMAND}` from spec/link_timing.py; do not edit"
KCONFIG_END = "    # end generated: link_timing"


def kconfig_block() -> list[str]:
    """SWARMFORM_LAYER_TIMEOUT_MS's defaults: ESP-NOW's figure with ESP-NOW on, else the host link's.
    Kconfig cannot see the export, so these are the Q16 (int8: the ESP32-C3's) figures; the help
    names the f32 ones (a classic ESP32 with an f32 or w8a32 export)."""
    e2 = {link.name: timing(link, 2) for link in LINKS}
    e4 = {link.name: timing(link, 4) for link in LINKS}
    return [KCONFIG_BEGIN,
            f"    default {e2['espnow'].timeout_ms} if SWARMFORM_ESPNOW",
            f"    default {e2['uart0'].timeout_ms} if SWARMFORM_LINK_UART0",
            f"    default {e2['usb_cdc'].timeout_ms}",
            "    help",
            f"        A layer of {K_MAX} neighbours' messages (hidden {HIDDEN}, int8) takes "
            f"{e2['espnow'].layer_ms[0]:.1f} ms",
            f"        by ESP-NOW at 1 Mbit/s, {e2['uart0'].layer_ms[0]:.1f} ms on UART0 at {UART0_BAUD}, "
            f"{e2['usb_cdc'].layer_ms[0]:.1f} ms by USB;",
            f"        the defaults are {MARGIN:g}x that where two layers and the compute fit the "
            f"{TICK_MS:.0f} ms tick,",
            "        else the longest that fits (ports/common/link_timing.h). f32 or w8a32 exports",
            f"        (classic ESP32): {e4['espnow'].timeout_ms} (ESP-NOW), {e4['uart0'].timeout_ms} "
            f"(UART0), {e4['usb_cdc'].timeout_ms} (USB).",
            KCONFIG_END]


def kconfig(text: str) -> str:
    """Kconfig.projbuild `text` with its generated block rewritten."""
    if text.count(KCONFIG_BEGIN) != 1 or text.count(KCONFIG_END) != 1:
        raise ValueError(f"{KCONFIG.name}: needs one '{KCONFIG_BEGIN.strip()}' line and one "
                         f"'{KCONFIG_END.strip()}' line")
    head, rest = text.split(KCONFIG_BEGIN + "\n")
    tail = rest.split(KCONFIG_END + "\n", 1)[1]
    return head + "\n".join(kconfig_block()) + "\n" + tail


def table() -> str:
    rows = ["| link | messages | layer 0 ms | layer 1 ms | timeout ms | margin | "
            f"tick ms (of {TICK_MS:.0f}) | fits |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for link in LINKS:
        for e in ELEM_BYTES:
            t = timing(link, e)
            rows.append(f"| {link.doc} | {'Q16' if e == 2 else 'f32'} hidden {t.hidden} | "
                        f"{t.layer_ms[0]:.2f} | {t.layer_ms[1]:.2f} | {t.timeout_ms} | {t.margin:.2f} | "
                        f"{t.tick_ms:.1f} | "
                        f"{'yes' if t.fits else 'no'} |")
    return "\n".join(rows)


def outputs(firmware: Path) -> dict[Path, str]:
    """The files generated from here, under the firmware folder `firmware`: path -> text."""
    kconfig_path = firmware / KCONFIG
    return {firmware / HEADER: header(), kconfig_path: kconfig(kconfig_path.read_text())}


if __name__ == "__main__":
    print(table())
