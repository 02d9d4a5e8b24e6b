"""`swarmform robustness`: the BENCHMARK protocol under radio and sensing faults, one row a case
(hil_sim.robustness), in the batched world and, with --runtime, through `swarmform run`.  It drives
the trainer's actor and the runtime's boards, so it sits above both rooms, like the demo."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

from swarmform.hil_sim.options import add_channel_argument
from swarmform.spec.errors import InputError
from swarmform.spec.features import A_MAX


def add_robustness_arguments(p) -> None:
    p.add_argument("--model", required=True)
    p.add_argument("--compare", nargs="*", default=None, help="more model files, side by side")
    p.add_argument("--n", type=int, default=None, help="team size (default: the model's)")
    p.add_argument("--shape", default="all", help="comma-separated shapes or JSON files, or 'all'")
    p.add_argument("--cases", default=None, help="comma-separated case names (default: every case)")
    p.add_argument("--refuse-late", action="store_true",
                   help="also the first model under the rule before contract v2 (a message not in by "
                        "its own tick's deadline is refused): what the message cache buys")
    p.add_argument("--seeds", type=int, default=5, help="seeds per shape")
    p.add_argument("--episodes", type=int, default=None, help="per seed (default: BENCHMARK's)")
    p.add_argument("--horizon", type=int, default=None, help="steps (default: BENCHMARK's)")
    p.add_argument("--clock", default="world", choices=["world", "free"],
                   help="free: every case with the boards on their own crystals (swarmform eval --clock "
                        "free); the cases with the radio's modelled clocks, latency or jitter are then "
                        "left out")
    add_channel_argument(p)
    p.add_argument("--json", default=None, help="write every row (and per-shape metrics) as JSON")
    p.add_argument("--runtime", default=None, metavar="EXPORT_DIR",
                   help="also run every case through `swarmform run` with native boards of this export")
    p.add_argument("--runtime-episodes", type=int, default=1, help="--runtime: episodes per shape")
    p.add_argument("--runtime-only", action="store_true", help="--runtime rows only (no batched rows)")


def cmd_robustness(args) -> int:
    """The BENCHMARK protocol under every case of hil_sim.robustness, for one model or several."""
    # torch loads here, not at import: `swarmform` reads this module's options on every call
    from swarmform.hil_sim.benchmark import EvalSpec, run_protocol
    from swarmform.hil_sim.robustness import BY_NAME, CASES, Case, format_rows
    from swarmform.hil_sim.scoring import mean_row
    from swarmform.trainer.checkpoint import load_model
    from swarmform.trainer.commands import resolve_many
    from swarmform.trainer.policy import ActorPolicy

    paths = [args.model, *(args.compare or [])]
    loaded = [load_model(p) for p in paths]
    n = args.n or int(loaded[0][1]["n_train"])
    templates = resolve_many(args.shape, n)
    cases = CASES if not args.cases else [BY_NAME[c.strip()] for c in args.cases.split(",")]
    clock = getattr(args, "clock", "world")
    if clock == "free":  # the boards' own crystals already are the free clocks; the batched free
        # world has no radio latency (trainer/free_time.py)
        cases = [c for c in cases if not c.radio.phase and not c.radio.latency and not c.radio.jitter]
    channel = getattr(args, "channel", "ideal")
    if channel != "ideal":  # every case on that channel; the modelled clock phases need boards apart
        if clock == "free":
            raise InputError(f"--channel {channel}: the shared channel is modelled for boards that tick "
                             "together; --clock free puts them on their own clocks")
        cases = [Case(c.name, replace(c.radio, channel=channel), c.noise) for c in cases if not c.radio.phase]
    names = [Path(p).stem if k == 0 else f"{Path(p).stem}#{k}" for k, p in enumerate(paths)]
    policies = [(name, actor, A_MAX) for name, (actor, _) in zip(names, loaded, strict=True)]
    if args.refuse_late:  # the same first model under the rule before contract v2
        policies.append((f"{names[0]}-refuse", loaded[0][0], 0))
    rows: dict[str, dict[str, dict[str, float]]] = {}
    doc = {"n": n, "shapes": [t.name for t in templates], "models": dict(zip(names, paths, strict=True)),
           "rows": {}}
    spec = None
    for case in [] if args.runtime_only else cases:
        spec = EvalSpec(n, seeds=args.seeds, episodes=args.episodes, horizon=args.horizon,
                        noise=case.noise, radio=case.radio, clock=clock)
        rows[case.name] = {}
        for name, actor, max_age in policies:
            res = run_protocol(ActorPolicy(actor, max_age=max_age), templates, spec,
                               label=f"{case.name} {name}")
            rows[case.name][name] = mean_row([r.metrics for r in res])
            doc["rows"].setdefault(case.name, {})[name] = {
                "mean": rows[case.name][name], "shapes": {r.template.label: r.metrics for r in res}}
        got = ", ".join(f"{k} succ@0.25d {v['succ@0.25d']:.3f} worst robot {v['worst_robot']:.3f} "
                        f"coll/N {v['coll_per_n']:.3f}"
                        for k, v in rows[case.name].items())
        print(f"{case.name}: {got}", file=sys.stderr, flush=True)
    if rows:
        note = (f"{spec.seeds} seeds x {spec.episodes} episodes x {len(templates)} shapes "
                f"({', '.join(t.name for t in templates)}), horizon {spec.horizon}; batched world, "
                "hil_sim.radio" + ("; boards on free-running clocks" if clock == "free" else "")
                + (f"; every case on the shared channel {channel}" if channel != "ideal" else ""))
        print(format_rows(rows, n, note))
    if args.runtime:
        print(_runtime_rows(args, cases, templates, n, doc))
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


def _runtime_radio(r, export: Path):
    """A case's radio for `swarmform run`'s native boards: the frames on a shared channel are the
    export's own."""
    from swarmform.hil_sim.radio import RadioConfig
    from swarmform.runtime.commands import frame_bytes

    if not r.shared:
        return RadioConfig(r.loss, r.latency, r.jitter)
    wire = frame_bytes("native", export)
    return RadioConfig(r.loss, r.latency, r.jitter, channel=r.channel, wire_bytes=wire)


def _runtime_rows(args, cases, templates, n: int, doc: dict) -> str:
    """The same cases through `swarmform run`: native boards (the compiled C, board.c's cache) over
    Zenoh, episodes 0..K-1 of seed 0 per shape; lockstep, or `--clock free` for the free-clock cases
    (every board on its own drifting clock, the world on its own)."""
    from swarmform.hil_sim.robustness import format_rows
    from swarmform.hil_sim.scoring import mean_row
    from swarmform.runtime.run import RunSpec, run

    rows = {}
    for case in cases:
        r = case.radio
        spec = RunSpec(n=n, templates=templates, model=Path(args.runtime), backend="native",
                       mode="free" if r.phase else "lockstep", radio=_runtime_radio(r, Path(args.runtime)),
                       noise=case.noise, episodes=args.runtime_episodes, horizon=args.horizon, status=False)
        rr = run(spec)
        mean = mean_row([res.metrics for res in rr.results])
        rows[case.name] = {"boards": mean}
        doc.setdefault("runtime", {})[case.name] = {"mode": spec.mode, "mean": mean, "ticks": rr.ticks,
                                                    "wall_s": rr.wall_s}
        print(f"{case.name} (swarmform run, {spec.mode}): succ@0.25d {mean['succ@0.25d']:.3f} worst robot "
              f"{mean['worst_robot']:.3f} coll/N "
              f"{mean['coll_per_n']:.3f}, {rr.wall_s:.0f} s", file=sys.stderr, flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    note = (f"swarmform run, native boards of {args.runtime} over Zenoh, {args.runtime_episodes} "
            f"episode(s) x {len(templates)} shapes; lockstep, free-clock cases with --clock free")
    return format_rows(rows, n, note)
