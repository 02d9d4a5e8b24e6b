"""The slot handshake of boards in one process: their HANDSHAKE frames carried by the radio, step by step.

The boards decide everything (firmware/core/handshake.h); this file only moves bytes.  Time goes
in steps of `step_ms`: at each step every chunk sent during the step before reaches the boards in
range whose loss draw kept it (the k-th chunk a board sends draws as hil_sim.radio.handshake_lost
(..., k)), then every board is polled until it has nothing more to send.  trainer/handshake.py runs
the same steps batched, and tests/test_handshake.py holds the two equal.  Used by the in-process
runs (runtime/local.py, runtime/free_local.py) and bench/slots.py; the Zenoh world relays the same
frames as they come (runtime/world.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarmform.spec import protocol as P
from swarmform.spec.link_timing import HANDSHAKE_STEP_MS

from .switching import points_frames


@dataclass
class HandshakeRun:
    """What the boards reported at the end (Board.handshake of each) and how long it took."""

    reports: list[dict]
    steps: int
    frames: int  # chunks sent in all

    @property
    def claims(self) -> list[int | None]:
        return [r["claim"] for r in self.reports]

    @property
    def finished(self) -> bool:
        return all(r["finished"] for r in self.reports)

    @property
    def rounds(self) -> int:
        return max((r["round"] for r in self.reports), default=0)


def start_frames(n: int, i: int, z: list[float], points: np.ndarray, flags: int) -> list[bytes]:
    """What an operator gives board i before a handshake episode: its EPISODE (id, code, flags with
    EPISODE_HANDSHAKE) and the shape's points as SHAPE frames of epoch 0."""
    frames = [P.encode("EPISODE", {"team_size": n, "id": i, "z": [float(x) for x in z],
                                   "flags": flags | P.EPISODE_HANDSHAKE})]
    return frames + points_frames(points, epoch=0, at=0, tick=0)


def relay_handshake(engines: list, hear: np.ndarray, lost=None, max_steps: int = 20_000,
                    t0_ms: int = 0, step_ms: int = HANDSHAKE_STEP_MS) -> HandshakeRun:
    """Run the handshake of `engines` (each fed its start frames already) until every board is
    finished or `max_steps`.  hear (N, N) [sender, receiver]: in radio range; lost(k) -> (N, N)
    [sender, receiver] or None (no loss).  A board's answer to a chunk (an ERROR) is dropped here."""
    n = len(engines)
    sent = [0] * n
    air: list[tuple[int, bytes, int]] = []  # (sender, wire, its transmission index)
    frames, step = 0, 0
    tables: dict[int, np.ndarray] = {}
    per_send = -(-n // P.HANDSHAKE_CHUNK)
    for step in range(max_steps):
        now = t0_ms + step * step_ms
        for i, wire, k in air:
            reach = hear[i]
            if lost is not None:
                if k not in tables:
                    tables[k] = lost(k)
                reach = reach & ~tables[k][i]
            for j in np.flatnonzero(reach).tolist():
                engines[j].feed(wire, now)
        air = []
        for i, eng in enumerate(engines):
            step_sent = 0
            while chunks := eng.poll(now):
                step_sent += len(chunks)
                if step_sent > per_send:  # a board sends one table a step at most (handshake.h)
                    raise RuntimeError(f"board {i} sent {step_sent} chunks in one step at {now} ms: more "
                                       f"than one table of {per_send}")
                for w in chunks:
                    air.append((i, w, sent[i]))
                    sent[i] += 1
        frames += len(air)
        if all(e.handshake["finished"] for e in engines):
            break
    return HandshakeRun([e.handshake for e in engines], step + 1, frames)
