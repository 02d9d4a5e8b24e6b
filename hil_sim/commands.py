"""Command handlers that need the world only."""

from __future__ import annotations

import json
import sys

import numpy as np

from swarmform.spec.errors import InputError
from swarmform.spec.world import SensorNoise

from .benchmark import EvalSpec, ShapeResult, format_table, write_dump, write_json
from .radio import RadioConfig
from .scoring import score_episode, summarize
from .templates import ShapeError, Template, builtin, validate_points


def radio_from_args(args) -> RadioConfig | None:
    """eval's radio flags: None when none is given (every message in its own tick, no cache)."""
    flags = [getattr(args, f, None) for f in ("loss", "latency", "jitter")]
    channel = getattr(args, "channel", "ideal") or "ideal"
    if all(f is None for f in flags) and not getattr(args, "free_clocks", False) and channel == "ideal":
        return None
    loss, latency, jitter = (f or 0 for f in flags)
    phase = bool(getattr(args, "free_clocks", False))
    return RadioConfig(loss=loss, latency=latency, jitter=jitter, phase=phase, channel=channel)


def spec_from_args(args) -> EvalSpec:
    noise = SensorNoise(*args.noise) if getattr(args, "noise", None) else None
    clock = getattr(args, "clock", "world")
    if clock == "free" and getattr(args, "free_clocks", False):
        raise InputError("--clock free runs every board on its own crystal: --free-clocks (the radio's "
                         "modelled phases) would count them twice")
    channel = getattr(args, "channel", "ideal") or "ideal"
    if channel != "ideal" and (clock == "free" or getattr(args, "free_clocks", False)):
        raise InputError(f"--channel {channel}: the shared channel is modelled for boards that tick together "
                         "(lockstep); --clock free and --free-clocks put them on their own clocks")
    if clock == "free" and (getattr(args, "latency", None) or getattr(args, "jitter", None)):
        raise InputError("--clock free: the batched free-running world has no radio latency or jitter "
                         "(trainer/free_time.py); `swarmform run --clock free` has them")
    return EvalSpec(args.n, seeds=args.seeds, episodes=args.episodes, horizon=args.horizon, noise=noise,
                    radio=radio_from_args(args), clock=clock)


def report(args, results: list[ShapeResult], spec: EvalSpec, label: str, extra=None) -> None:
    print(format_table(args.n, results, spec, label, extra))
    if args.json:
        write_json(args.json, args.n, results)
    if args.dump_final:
        write_dump(args.dump_final, args.n, results)
    if args.plot:
        from .plot import plot_finals
        plot_finals(args.plot, results, title=f"{label}, N = {args.n}")


def cmd_score(args) -> int:
    """Re-score final positions written by --dump-final (collisions are not in a dump: coll/N = nan)."""
    results = []
    try:
        lines = open(args.dump).read().splitlines()
    except OSError as exc:
        raise ShapeError(f"{args.dump}: cannot read the dump ({exc.strerror})") from None
    for lineno, line in enumerate(lines, 1):
        where = f"{args.dump}:{lineno}"
        try:
            doc = json.loads(line)
            n, name, eps = int(doc["n"]), doc["shape"], np.asarray(doc["episodes"], dtype=float)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise ShapeError(f"{where}: not a final-position record ({exc})") from None
        if "template" in doc:
            tpl = Template(name, validate_points(doc["template"], where, n))
        else:
            tpl = builtin(name, n)
        if eps.ndim != 3 or eps.shape[1:] != (n, 2):
            raise ShapeError(f"{where}: 'episodes' must be [episodes][{n}][2], got {eps.shape}")
        scores = [score_episode(e, tpl.points) for e in eps]
        m = summarize(scores, np.full(len(eps), np.nan), n)
        results.append(ShapeResult(tpl, m, eps, scores))
    if not results:
        print(f"swarmform score: error: {args.dump}: no records", file=sys.stderr)
        return 2
    spec = EvalSpec(results[0].finals.shape[1], seeds=1, episodes=len(results[0].finals), horizon=0)
    print(format_table(spec.n, results, spec, "dump"))
    if args.json:
        write_json(args.json, spec.n, results)
    return 0
