"""The shared radio channel's presets: what one ESP-NOW broadcast costs on the air at each PHY rate.

A real swarm shares one 2.4 GHz channel: every robot in the room hears every broadcast, a frame
holds the channel for its airtime, and broadcasts are never acknowledged or retried, so two frames
that start in the same backoff slot are lost for everyone.  hil_sim/channel.py simulates that tick
by tick from these figures; the esp32 port sets the same PHY rate (ports/common/channel.h, generated
from here by `python -m swarmform.generated`).

Presets (`--channel` on run, eval, robustness and train):
  ideal       no channel: every broadcast reaches every robot in range in its tick (the benchmark's
              default, and every figure before protocol v6).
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
    idf_rate: str  # ESP-IDF's wifi_phy_rate_t for esp_now_set_peer_rate_config / esp_wifi_config_espnow_rate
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


# ---- a board's use of the channel: its layer windows and its transmit slot ----------------------
def slot_us(ch: Channel, wire_bytes: int) -> float:
    """One frame's turn on the channel: DIFS, the longest backoff and its airtime, so a frame handed
    over at its turn finds the last turn's frame done whatever the backoffs drew (with the mean
    backoff instead, turns that draw long push the rest of the round late, and the round's end
    comes in a crowd)."""
    return ch.difs_us + ch.cw_min * ch.slot_us + ch.airtime_us(wire_bytes)


def windows_us(ch: Channel, n: int, wire_bytes: tuple[int, int]) -> tuple[float, float]:
    """Each layer's window (the board's layer timeout) for a team of n on one channel: MARGIN x (the
    latency + n frames' turns), cut to what two windows leave of the tick after SENSE, the three
    stages and ACTION (as spec/link_timing.timing cuts a link's).  A board knows n from its EPISODE."""
    host = L.UART0.frame_ms(L.sense_wire_bytes()) + L.UART0.frame_ms(L.action_wire_bytes())
    room = (L.TICK_MS * 1000.0 - 1000.0 * host - 3 * STAGE_US) / 2.0
    return tuple(min(L.MARGIN * (LATENCY_US + n * slot_us(ch, b)), room) for b in wire_bytes)


def turns(ch: Channel, n: int, wire_bytes: tuple[int, int]) -> list[tuple[int, float]]:
    """[layer] (turns in a round, one turn's length in us): a round gives each board a turn of one
    frame's slot, as many as fit the layer's window after the latency (ids past that share a turn)."""
    out = []
    for b, w in zip(wire_bytes, windows_us(ch, n, wire_bytes), strict=True):
        turn = slot_us(ch, b)
        out.append((max(1, min(n, int((w - LATENCY_US) / turn))), turn))
    return out


def offsets_us(ch: Channel, n: int, wire_bytes: tuple[int, int]) -> list[list[float]]:
    """[layer][id] when board `id` hands its frame of each layer to the radio, from the start of that
    layer's round: its turn, id x the layer's frame slot, wrapped to the turns that fit.  Layer 0's
    round starts when the board's stage a is done; layer 1's a round of layer 0, the longest
    backoff and a stage later (layer1_round_us; a board not done with stage b by its turn sends when
    it is, and carrier sense and backoff sort it out).  In lockstep every board's
    stage ends at once, so without turns all N frames would contend in the same instant and, with a
    backoff of 0..CWmin slots, most would collide (16 slots for 100 boards at 6 Mbit/s); with them
    each frame finds the channel idle."""
    return [[(i % k) * turn for i in range(n)] for k, turn in turns(ch, n, wire_bytes)]


def layer1_round_us(ch: Channel, n: int, wire_bytes: tuple[int, int]) -> float:
    """Layer 1's round starts this long after layer 0's: a round of layer-0 turns, then stage b."""
    k, turn = turns(ch, n, wire_bytes)[0]
    return k * turn + STAGE_US
