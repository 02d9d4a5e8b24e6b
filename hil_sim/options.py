"""The world room's command-line options: the BENCHMARK protocol's (read by hil_sim/commands.py
spec_from_args and radio_from_args, for `teacher` and `eval`) and `swarmform score`'s.

Nothing heavy here: `swarmform` builds its parser from these on every call.
"""

from __future__ import annotations


def add_protocol_arguments(p, n_default: int | None = 10) -> None:
    p.add_argument("--n", type=int, default=n_default,
                   help="team size (any N >= 3)" if n_default else "team size (default: the model's)")
    p.add_argument("--shape", default="all",
                   help="triangular|hexagonal|circular|rectangular|all, or a JSON shape file")
    p.add_argument("--seeds", type=int, default=None, help="seeds per shape (default: BENCHMARK's, "
                   "5, or 2 from N = 100 on)")
    p.add_argument("--episodes", type=int, default=None, help="per seed (default: BENCHMARK's)")
    p.add_argument("--horizon", type=int, default=None, help="steps (default: BENCHMARK's)")
    p.add_argument("--noise", type=float, nargs=3, metavar=("RANGE_M", "BEARING_RAD", "HEADING_RAD"),
                   default=None, help="Gaussian sensing noise (off by default)")
    p.add_argument("--json", default=None, help="write the table as JSON")
    p.add_argument("--plot", default=None, help="draw final configurations to this PNG")
    p.add_argument("--dump-final", default=None, help="write final positions, one JSON line per shape")


def add_channel_argument(p) -> None:
    from swarmform.spec.channel import PRESETS

    p.add_argument("--channel", default="ideal", choices=PRESETS,
                   help="the radio channel: ideal (every broadcast in range arrives in its tick), or one "
                        "shared ESP-NOW channel at 1, 6 or 24 Mbit/s: airtime, carrier sense, backoff, "
                        "collisions, layer windows, receive queues (docs/radio.md)")


def add_radio_arguments(p) -> None:
    p.add_argument("--loss", type=float, default=None,
                   help="radio: loss probability per message and receiver (any radio flag turns the "
                        "radio on: boards use cached copies of late or lost messages, hil_sim.radio)")
    p.add_argument("--latency", type=int, default=None, help="radio latency, ticks")
    p.add_argument("--jitter", type=int, default=None, help="radio: extra latency uniform in 0..JITTER ticks")
    p.add_argument("--free-clocks", action="store_true",
                   help="radio: boards on free-running clocks (random phase, +-2%% drift)")
    add_channel_argument(p)


def add_score_arguments(p) -> None:
    p.add_argument("dump")
    p.add_argument("--json", default=None)
