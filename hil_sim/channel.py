"""One shared channel, a tick at a time: which broadcasts collide, which come in after their layer
closed, and which never get on the air (spec/channel.py has the presets' figures).

The model of a lockstep tick (times from the SENSE, which every board gets at once):
  - every board computes stage a (a third of spec/link_timing.compute_ms() a stage); its layer-0
    window (spec/channel.windows_us) runs from then, and it holds its frame for its turn
    (spec/channel.offsets_us: id x a frame's slot), so a lockstep team's frames do not all contend
    in the same instant;
  - a board's layer 0 is in when every kept neighbour's frame (its K_MAX nearest inside r_comm) came
    in, or at its window's close; then stage b, its layer-1 window, its turn, its layer-1 frame;
  - the channel is one collision domain (every robot in the room senses every frame, ESP-NOW reaches
    metres): a frame waits for DIFS + its backoff slots (drawn once from 0..CWmin: a broadcast is
    never acknowledged, so never retried) counted only while the channel is idle, frozen while it
    is busy (802.11 DCF); frames whose backoff ends in the same slot start together and are lost
    for every receiver; a frame holds the channel for its airtime;
  - a frame that ends after a receiver's window for its layer closed arrives late (delay 1: the
    board's cache takes it for its next tick, at age 1); a frame that has not started when the next
    tick's SENSE comes is dropped unsent (the next tick's frame replaces it);
  - a receiver's radio queue holds QUEUE frames while its loop computes a stage; more frames ending
    inside one of its compute spans are dropped at the queue.  Only frames of robots in r_comm are
    queued: the esp32 port's receive callback drops a frame whose sender its last SENSE did not list.
    The queue's drops do not feed back into when the board's layer closes (a simplification).
Frames reach only receivers inside r_comm (what a board's SENSE list keeps); robots farther away
still take their airtime, collide and wait, which is what the shared channel costs.

`simulate` runs E episodes' ticks at once (one round per transmission, vectorised over episodes);
both radio forms (hil_sim/radio.py) call it with the same draws, so they agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarmform.spec import channel as C
from swarmform.spec import link_timing as L
from swarmform.spec.channel import Channel
from swarmform.spec.features import K_MAX

QUEUE = 8  # frames a receiver's radio queue holds while its loop is busy
TICK_US = L.TICK_MS * 1000.0
STAGE_US = float(C.STAGE)  # one policy stage, whole microseconds as the boards count it


@dataclass
class TickOutcome:
    """What the channel did to a tick of E episodes: (E, 2, N, N) [episode, layer, sender, receiver]."""

    lost: np.ndarray  # collided, dropped unsent or at a full queue
    late: np.ndarray  # came in after the receiver's window for that layer
    busy_us: np.ndarray  # (E,) the channel's time on the air this tick
    collided: np.ndarray  # (E,) frames that collided
    unsent: np.ndarray  # (E,) frames that never got on the air
    queue_dropped: np.ndarray  # (E,) (frame, receiver) pairs dropped at a full queue


def kept_neighbours(pos: np.ndarray, r_comm: float, k: int = K_MAX) -> np.ndarray:
    """(E, N, N) [receiver, sender]: the k nearest robots inside r_comm of each receiver (its SENSE's
    kept neighbours, from true positions)."""
    d = np.sqrt(((pos[:, :, None, :] - pos[:, None, :, :]) ** 2).sum(-1))
    n = d.shape[-1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    d = np.where(d < r_comm, d, np.inf)
    order = np.argsort(d, axis=-1, kind="stable")[..., :k]
    kept = np.zeros(d.shape, dtype=bool)
    np.put_along_axis(kept, order, np.take_along_axis(d, order, -1) < np.inf, -1)
    return kept


def simulate(ch: Channel, backoff: np.ndarray, hear: np.ndarray, kept: np.ndarray, lost: np.ndarray,
             wire_bytes: tuple[int, int]) -> TickOutcome:
    """One tick of E episodes.  backoff (E, 2, N) slots drawn per frame from 0..cw_min; hear (E, N, N)
    [sender, receiver] in r_comm; kept (E, N, N) [receiver, sender]; lost (E, 2, N, N) [layer,
    sender, receiver] the radio's own losses (fading: they reach no one's queue)."""
    e, _, n = backoff.shape
    f = 2 * n
    sender = np.tile(np.arange(n), 2)
    layer = np.repeat([0, 1], n)
    air = np.where(layer == 0, ch.airtime_us(wire_bytes[0]), ch.airtime_us(wire_bytes[1]))
    w0, w1 = C.windows_us(ch, n, wire_bytes)
    hold = np.concatenate(C.offsets_us(ch, n, wire_bytes))  # (F,) each frame's turn in its layer's round
    round1 = STAGE_US + C.layer1_round_us(ch, n, wire_bytes)  # when layer 1's round starts
    ready = np.full((e, f), np.inf)
    ready[:, :n] = STAGE_US + hold[:n]
    bo = backoff.reshape(e, f).astype(np.float64)
    pending = np.zeros((e, f), dtype=bool)
    pending[:, :n] = True
    t_free = np.zeros(e)
    end = np.full((e, f), np.nan)
    sent = np.zeros((e, f), dtype=bool)
    coll = np.zeros((e, f), dtype=bool)
    busy = np.zeros(e)
    # per receiver: layer closes (c), deadlines, and what came in on time from kept neighbours
    c = np.full((e, 2, n), np.nan)  # when its layer 0 / 1 was in (all kept, or the window's close)
    deadline = np.full((e, 2, n), np.inf)
    deadline[:, 0] = STAGE_US + w0
    got = np.zeros((e, 2, n, n), dtype=bool)  # [episode, layer, sender, receiver] heard, not lost
    on_time = np.zeros((e, 2, n, n), dtype=bool)
    wait1 = np.zeros((e, n, n), dtype=bool)  # [receiver, sender] layer 1 waits for: kept, m0 in
    last_in = np.zeros((e, 2, n))  # latest on-time arrival of a kept neighbour's frame

    def close(lay: int, who: np.ndarray, at: np.ndarray) -> None:
        """Receivers `who` (E, N) close layer `lay` at `at`: layer 0 hands over the layer-1 frame."""
        c[:, lay][who] = at[who]
        if lay == 0:
            ready[:, n:][who] = np.maximum(at + STAGE_US, round1 + hold[None, n:])[who]
            pending[:, n:] |= who
            deadline[:, 1][who] = (at + STAGE_US + w1)[who]
            wait1[who] = (kept & on_time[:, 0].transpose(0, 2, 1))[who]

    def complete(lay: int) -> None:
        """Receivers whose every awaited neighbour's frame of `lay` came in on time close now."""
        want = kept if lay == 0 else wait1
        have = on_time[:, lay].transpose(0, 2, 1)  # [receiver, sender]
        done = np.isnan(c[:, lay]) & ~(want & ~have).any(-1)
        if lay == 1:
            done &= ~np.isnan(c[:, 0])
        if done.any():
            close(lay, done, np.maximum(last_in[:, lay], STAGE_US if lay == 0 else c[:, 0] + STAGE_US))

    complete(0)  # a board with no kept neighbour needs nobody
    complete(1)
    for _ in range(4 * f + 4):
        base = np.maximum(ready, t_free[:, None]) + ch.difs_us
        start = np.where(pending, base + bo * ch.slot_us, np.inf)
        s_min = start.min(1)
        # windows that close before the next frame can start: those boards go on without the rest
        shut = False
        for lay in (0, 1):
            due = np.isnan(c[:, lay]) & (deadline[:, lay] <= s_min[:, None])
            if lay == 1:
                due &= ~np.isnan(c[:, 0])
            if due.any():
                close(lay, due, deadline[:, lay])
                shut = True
        if shut:
            continue
        active = s_min < TICK_US
        if not active.any():
            break
        group = pending & (start < s_min[:, None] + ch.slot_us) & active[:, None]
        size = group.sum(1)
        ends = np.where(group, s_min[:, None] + air, np.nan)
        tx_end = np.where(active, np.nanmax(np.where(group, ends, -np.inf), 1), t_free)
        # the rest counted down the idle slots up to s_min, then froze while the channel was busy
        rest = pending & ~group & active[:, None]
        idle = np.clip(np.floor((s_min[:, None] - base) / ch.slot_us + 1e-9), 0, None)
        bo = np.where(rest & (base <= s_min[:, None]), bo - np.minimum(idle, bo), bo)
        end = np.where(group, ends, end)
        sent |= group
        coll |= group & (size > 1)[:, None]
        pending &= ~group
        busy += np.where(active, tx_end - s_min, 0.0)
        t_free = np.where(active, tx_end, t_free)
        # deliveries of this round's frame (one per episode unless they collided)
        ok = group & (size == 1)[:, None]
        if ok.any():
            ei, fi = np.nonzero(ok)
            lay, j, t_end = layer[fi], sender[fi], end[ei, fi]
            heard = hear[ei, j] & ~lost[ei, lay, j]  # (M, N) receivers
            got[ei, lay, j] = heard
            in_time = heard & (t_end[:, None] <= deadline[ei, lay])
            on_time[ei, lay, j] = in_time
            for lay_ in (0, 1):
                m = lay == lay_
                if m.any():
                    want = (kept if lay_ == 0 else wait1)[ei[m], :, j[m]] & in_time[m]  # (M, N) receivers
                    cur = last_in[ei[m], lay_]
                    last_in[ei[m], lay_] = np.where(want, np.maximum(cur, t_end[m][:, None]), cur)
            complete(0)
            complete(1)
    unsent = pending.reshape(e, 2, n)
    sent_ = (sent & ~coll).reshape(e, 2, n)
    # the receive queue: frames from robots in range that end inside one of the receiver's stages
    ends = end.reshape(e, 2, n)
    spans = [(np.zeros((e, n)), np.full((e, n), STAGE_US))]
    spans += [(c[:, lay], c[:, lay] + STAGE_US) for lay in (0, 1)]
    queued = np.zeros((e, 2, n, n), dtype=bool)
    reach = got & sent_[..., None]
    for lo, hi in spans:
        inside = reach & (ends[..., None] >= lo[:, None, None, :]) & (ends[..., None] < hi[:, None, None, :])
        # the receiver takes them in arrival order: the first QUEUE fit
        t = np.where(inside, ends[..., None], np.inf).reshape(e, 2 * n, n)
        rank = np.argsort(np.argsort(t, axis=1, kind="stable"), axis=1, kind="stable")
        over = (rank >= QUEUE).reshape(e, 2, n, n) & inside
        queued |= over
    lost_out = ~(got & sent_[..., None]) | queued
    late = ~lost_out & ~on_time
    return TickOutcome(lost_out, late, busy, coll.sum(1), unsent.reshape(e, f).sum(1), queued.sum((1, 2, 3)))
