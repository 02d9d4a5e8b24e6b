"""hil_sim: the formation world of docs/BENCHMARK.md (no learning code lives here; its constants are
spec/world.py's).

Modules: templates (shapes), start (episode sampler, slots), physics (unicycle,
contacts, push-apart), sensing (neighbour graph, body-frame measurements), world (the batched
simulator), scoring (rotation + Hungarian), benchmark (the protocol and its table), reference
(a plain per-robot implementation that tests hold the batched world to).

The names below load on first use (PEP 562): importing `swarmform.spec.errors` for the CLI's
error type must not pull in torch through the world, so `swarmform --help` stays instant.
"""

from __future__ import annotations

import importlib

_LAZY = {"BUILTIN": "templates", "ShapeError": "templates", "Template": "templates", "World": "world"}

__all__ = ["BUILTIN", "ShapeError", "Template", "World"]


def __getattr__(name: str):
    room = _LAZY.get(name)
    if room is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{room}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
