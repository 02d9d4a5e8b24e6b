"""The shared radio channel's presets: what one ESP-NOW broadcast costs on the air at each PHY rate.

A real swarm shares one 2.4 GHz channel: every robot in the room hears every broadcast, a frame
holds the channel for its airtime, and broadcasts are never acknowledged or retried, so two frames
that start in the same backoff slot are lost for everyone.  hil_sim/channel.py simulates that tick
by tick from these figures; the esp32 port sets the same PHY rate (ports/common/channel.h, generated
from here by `python -m swarmform.generated`).

Presets (`--channel` on run, eval, robustness and train):
  ideal       no channel: every broadcast reaches every robot in range in its tick (the benchmark's
              default, and every figure measured before the shared channel).
  espnow-1m   802.11b DSSS at 1 Mbit/s, ESP-NOW's default rate.  IEEE Std 802.11-2020 clause 15
              (DSSS PHY characteristics): slot 20 us, SIFS 10 us, CWmin 31, long PLCP preamble
              144 us + PLCP header 48 us = 192 us (ESP-IDF sends 1 Mbit/s with the long preamble:
              WIFI_PHY_RATE_1M_L), then 8 us a byte.
  espnow-6m   802.11g ERP-OFDM at 6 Mbit/s (clauses 17 and 18): preamble 16 us + SIGNAL 4 us, OFDM
              symbols of 4 us carrying 24 data bits (the 16-bit SERVICE field and 6 tail bits
              included), 6 us signal extension in the 2.4 GHz band, short slot 9 us, SIFS 10 us,
              CWmin 15.  ESP-IDF: WIFI_PHY_RATE_6M.
  espnow-24m  the same at 24 Mbit/s: 96 data bits a symbol.  WIFI_PHY_RATE_24M.
Every preset's frame carries ESPNOW_FRAME_OVERHEAD_BYTES (43: MAC header 24, category 1, OUI 3,
random 4, vendor element 7, FCS 4; spec/link_timing.py) besides the swarmform frame.  DIFS is SIFS +
2 slots.  A broadcast draws its backoff once from 0..CWmin (no acknowledgement: never doubled).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from . import link_timing as L
from .link_timing import ESPNOW_FRAME_OVERHEAD_BYTES

STAGE_US = L.compute_ms() * 1000.0 / 3.0  # one policy stage on a board (a third of the tick's compute)
LATENCY_US = 1000.0  # the Wi-Fi task's queue to the board's loop (spec/link_timing.py's ESP-NOW latency)


@dataclass(frozen=True)
class Channel:
    name: str
    doc: str
    rate_bps: float
    ofdm: bool
    preamble_us: float  # DSSS: PLCP preamble + header; OFDM: preamble + SIGNAL
    slot_us: float
    sifs_us: float
    cw_min: int
    idf_rate: str  # ESP-IDF's wifi_phy_rate_t for esp_now_set_peer_rate_config
    signal_extension_us: float = 0.0  # ERP-OFDM in 2.4 GHz

    @property
    def difs_us(self) -> float:
        return self.sifs_us + 2.0 * self.slot_us

    def airtime_us(self, wire_bytes: int) -> float:
        """The time one broadcast of a `wire_bytes` swarmform frame holds the channel (after its
        DIFS and backoff)."""
        bits = 8 * (ESPNOW_FRAME_OVERHEAD_BYTES + wire_bytes)
        if not self.ofdm:
            return self.preamble_us + bits * 1e6 / self.rate_bps
        per_symbol = self.rate_bps * 4e-6  # data bits an OFDM symbol carries
        symbols = math.ceil((16 + bits + 6) / per_symbol)  # SERVICE + PSDU + tail
        return self.preamble_us + 4.0 * symbols + self.signal_extension_us

    def mean_access_us(self) -> float:
        """DIFS + the mean backoff: what a frame waits on an idle channel before it goes out."""
        return self.difs_us + 0.5 * self.cw_min * self.slot_us


CHANNELS: dict[str, Channel] = {c.name: c for c in (
    Channel("espnow-1m", "802.11b DSSS 1 Mbit/s (ESP-NOW's default)", 1e6, False, 192.0, 20.0, 10.0, 31,
            "WIFI_PHY_RATE_1M_L"),
    Channel("espnow-6m", "802.11g ERP-OFDM 6 Mbit/s", 6e6, True, 20.0, 9.0, 10.0, 15, "WIFI_PHY_RATE_6M",
            6.0),
    Channel("espnow-24m", "802.11g ERP-OFDM 24 Mbit/s", 24e6, True, 20.0, 9.0, 10.0, 15, "WIFI_PHY_RATE_24M",
            6.0),
)}
PRESETS = ("ideal", *CHANNELS)  # what --channel takes


def channel(name: str) -> Channel | None:
    """The preset `name` (None for "ideal"); a ValueError naming the presets for anything else."""
    if name == "ideal":
        return None
    if name not in CHANNELS:
        raise ValueError(f"channel {name!r}: expected one of {', '.join(PRESETS)}")
    return CHANNELS[name]


# ---- a board's use of the channel: its layer windows and its turn (whole microseconds, as the
# esp32 port's ports/common/channel_turns.c computes them; tests/test_channel.py holds the two equal)
STAGE = round(STAGE_US)
MARGIN_PERCENT = round(L.MARGIN * 100)
_HOST_US = 1000.0 * (L.UART0.frame_ms(L.sense_wire_bytes()) + L.UART0.frame_ms(L.action_wire_bytes()))
ROOM = math.floor((L.TICK_MS * 1000.0 - _HOST_US - 3 * STAGE_US) / 2.0)  # the longest window that fits
LATENCY = round(LATENCY_US)


def slot_us(ch: Channel, wire_bytes: int) -> int:
    """One frame's turn on the channel: DIFS, the longest backoff and its airtime, so a frame handed
    over at its turn finds the last turn's frame done whatever the backoffs drew (with the mean
    backoff instead, turns that draw long push the rest of the round late, and the round's end
    comes in a crowd)."""
    return math.ceil(ch.difs_us + ch.cw_min * ch.slot_us + ch.airtime_us(wire_bytes) - 1e-9)


def windows_us(ch: Channel, n: int, wire_bytes: tuple[int, int]) -> tuple[int, int]:
    """Each layer's window (the board's layer timeout) for a team of n on one channel: MARGIN x (the
    latency + n frames' turns), cut to what two windows leave of the tick after SENSE, the three
    stages and ACTION (as spec/link_timing.timing cuts a link's).  A board knows n from its EPISODE."""
    return tuple(min(MARGIN_PERCENT * (LATENCY + n * slot_us(ch, b)) // 100, ROOM) for b in wire_bytes)


def turns(ch: Channel, n: int, wire_bytes: tuple[int, int]) -> list[tuple[int, int]]:
    """[layer] (turns in a round, one turn's length in us): a round gives each board a turn of one
    frame's slot, as many as fit the layer's window after the latency (ids past that share a turn)."""
    out = []
    for b, w in zip(wire_bytes, windows_us(ch, n, wire_bytes), strict=True):
        turn = slot_us(ch, b)
        out.append((max(1, min(n, (w - LATENCY) // turn)), turn))
    return out


def offsets_us(ch: Channel, n: int, wire_bytes: tuple[int, int]) -> list[list[int]]:
    """[layer][id] when board `id` hands its frame of each layer to the radio, from the start of that
    layer's round: its turn, id x the layer's frame slot, wrapped to the turns that fit.  Layer 0's
    round starts when the board's stage a is done; layer 1's a round of layer 0 and a stage later
    (layer1_round_us; a board not done with stage b by its turn sends when it is, and carrier sense
    and backoff sort it out).  In lockstep every board's stage ends at once, so without turns all N
    frames would contend in the same instant and, with a backoff of 0..CWmin slots, most would
    collide (16 slots for 100 boards at 6 Mbit/s); with them each frame finds the channel idle."""
    return [[(i % k) * turn for i in range(n)] for k, turn in turns(ch, n, wire_bytes)]


def layer1_round_us(ch: Channel, n: int, wire_bytes: tuple[int, int]) -> int:
    """Layer 1's round starts this long after layer 0's: a round of layer-0 turns, then stage b."""
    k, turn = turns(ch, n, wire_bytes)[0]
    return k * turn + STAGE


# ---- the generated header: what the esp32 port needs of a preset --------------------------------
HEADER = Path("ports") / "common" / "channel.h"  # under the firmware folder


def _macro(name: str) -> str:
    return name.upper().replace("-", "_")


def header() -> str:
    """ports/common/channel.h: every preset's PHY mode and rate (ESP-IDF's enums), its frame turns at
    the design point's frames (hidden 32; Q16 and f32 messages), and the window's parts, for
    ports/common/channel_turns.c; SWARMFORM_CHANNEL_<PRESET> picks one (default espnow-1m)."""
    d = lambda name, value, doc="": f"#define {name} {value}" + (f" /* {doc} */" if doc else "")  # noqa: E731
    lines = ["/*", f" * channel.h - GENERATED by `{L.COMMAND}` from spec/channel.py; do not edit.",
             " * The shared channel's presets as the esp32 port uses them: the PHY rate it sets, and the",
             " * turn (DIFS + the longest backoff + airtime) of a layer's frame at the design point's",
             " * frames, from which channel_turns.c computes a board's window and turn for a team of N.",
             " * Include policy_model.h first: its POLICY_MSG_ELEM_BYTES picks the frame size.", " */",
             "#ifndef CHANNEL_H", "#define CHANNEL_H", "",
             d("CHANNEL_LATENCY_US", f"{LATENCY}u", "the Wi-Fi task's queue to the loop"),
             d("CHANNEL_STAGE_US", f"{STAGE}u", "one policy stage (spec/link_timing.compute_ms / 3)"),
             d("CHANNEL_ROOM_US", f"{ROOM}u", "the longest window two layers leave of the tick"),
             d("CHANNEL_MARGIN_PERCENT", f"{MARGIN_PERCENT}u", "a window covers the round this much over"),
             ""]
    for ch in CHANNELS.values():
        m = f"CHANNEL_{_macro(ch.name)}"
        lines += [f"/* {ch.name}: {ch.doc} */",
                  d(f"{m}_PHY_MODE", "WIFI_PHY_MODE_11G" if ch.ofdm else "WIFI_PHY_MODE_11B"),
                  d(f"{m}_PHY_RATE", ch.idf_rate)]
        for e in L.ELEM_BYTES:
            for layer in (0, 1):
                lines.append(d(f"{m}_TURN_US_L{layer}_E{e}",
                               f"{slot_us(ch, L.message_wire_bytes(layer, L.HIDDEN, e))}u"))
    lines += ["", "/* the chosen preset (the esp32 port's Kconfig sets one) */",
              "#if defined(SWARMFORM_CHANNEL_ESPNOW_6M)", "#define CHANNEL_PICK(x) CHANNEL_ESPNOW_6M_##x",
              "#elif defined(SWARMFORM_CHANNEL_ESPNOW_24M)", "#define CHANNEL_PICK(x) CHANNEL_ESPNOW_24M_##x",
              "#else", "#define CHANNEL_PICK(x) CHANNEL_ESPNOW_1M_##x", "#endif",
              "#define CHANNEL_PHY_MODE CHANNEL_PICK(PHY_MODE)",
              "#define CHANNEL_PHY_RATE CHANNEL_PICK(PHY_RATE)",
              "#if defined(POLICY_MSG_ELEM_BYTES) && POLICY_MSG_ELEM_BYTES == 4",
              "#define CHANNEL_TURN_US_L0 CHANNEL_PICK(TURN_US_L0_E4)",
              "#define CHANNEL_TURN_US_L1 CHANNEL_PICK(TURN_US_L1_E4)", "#else",
              "#define CHANNEL_TURN_US_L0 CHANNEL_PICK(TURN_US_L0_E2)",
              "#define CHANNEL_TURN_US_L1 CHANNEL_PICK(TURN_US_L1_E2)", "#endif", "",
              "#endif /* CHANNEL_H */", ""]
    return "\n".join(lines)


def outputs(firmware: Path) -> dict[Path, str]:
    return {firmware / HEADER: header()}

