"""The Zenoh configuration every process of a run opens its session with."""

from __future__ import annotations

import zenoh


def config(mode: str, listen: list[str] | None = None, connect: list[str] | None = None) -> zenoh.Config:
    """A loopback-friendly config: no multicast scouting (nothing leaves the endpoints named), and
    for peers no gossip (a board talks to the router, not to every other board)."""
    import json

    if mode not in ("router", "peer", "client"):
        raise ValueError(f"zenoh mode {mode!r}: router, peer or client")
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    if mode == "peer":
        c.insert_json5("scouting/gossip/enabled", "false")
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(connect))
    return c
