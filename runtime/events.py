"""Events taken off a queue in batches, on both sides of a run (the world peer and a board gateway).

Zenoh's callbacks put each sample on a queue.Queue; the thread that handles them takes all that are
waiting at once, so what one batch produces goes out in one put per gateway (runtime/gateway_batch.py)
instead of one per message.
"""

from __future__ import annotations

import queue


def waiting_events(q: queue.Queue, timeout: float, most: int = 4096) -> list:
    """The next event (waiting up to `timeout`) and every one already behind it, up to `most`: one
    batch to handle, and what it produces goes out in one put per gateway."""
    try:
        out = [q.get(timeout=timeout)]
    except queue.Empty:
        return []
    while len(out) < most:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            break
    return out
