"""hil_sim: the formation world of ../shared/BENCHMARK.md (no learning code lives here).

Rooms: config (constants), templates (shapes), start (episode sampler, slots), physics (unicycle,
contacts, push-apart), sensing (neighbour graph, body-frame measurements), world (the batched
simulator), scoring (rotation + Hungarian), benchmark (the protocol and its table), reference
(a plain per-robot implementation that tests hold the batched world to).
"""

from .config import DEFAULT, SensorNoise, WorldConfig
from .templates import BUILTIN, ShapeError, Template
from .world import World

__all__ = ["DEFAULT", "BUILTIN", "SensorNoise", "ShapeError", "Template", "World", "WorldConfig"]
