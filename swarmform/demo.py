"""`swarmform demo`, the main job: the whole chain on the shipped N = 10 model (compiler, toolchain,
runtime), so it lives above the rooms it drives."""

from __future__ import annotations

import os
import time
from pathlib import Path

from swarmform.models import DIR as MODELS


def add_demo_arguments(p) -> None:
    p.add_argument("--model", default=str(MODELS / "n10.pt"))
    p.add_argument("--out", default="demo_out", help="folder for the export, PNG, JSON and log")
    p.add_argument("--episodes", type=int, default=2, help="per shape")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=int, default=None)
    p.add_argument("--calib", type=int, default=8, help="int8 calibration episodes")
    p.add_argument("--switch", default=SWITCH,
                   help="the formation switching episode of step 5 (as `swarmform run --switch`); "
                        "'' skips it")


SWITCH = "triangular@0,circular@150,hexagonal@300,rectangular@450"


def cmd_demo(args) -> int:
    """The main job: export the shipped N = 10 model to int8 C, build the host firmware, run 10 native
    boards over Zenoh in lockstep on the four shapes, print the table, save a PNG."""
    from swarmform.export.commands import export, torch_threads
    from swarmform.hil_sim.templates import resolve
    from swarmform.runtime.commands import report
    from swarmform.runtime.run import RunSpec, run
    from swarmform.toolchain.host import build_host_port

    torch_threads(getattr(args, "threads", 1))  # small batches: 1 thread is 20x faster on a busy machine
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    exp = out / "n10-int8"
    steps = 5 if args.switch else 4
    print(f"[1/{steps}] export {args.model} -> {exp} (int8, RP2040 budget)", flush=True)
    export(args.model, "int8", exp, target="rp2040", calib=args.calib, force=True)
    print(f"[2/{steps}] build the host firmware (firmware/core + ports/host)", flush=True)
    prog = build_host_port(exp)
    print(f"      {prog} ({os.path.getsize(prog):,} bytes)", flush=True)
    print(f"[3/{steps}] 10 native boards over Zenoh, lockstep, {args.episodes} episode(s) per shape",
          flush=True)
    spec = RunSpec(n=10, templates=resolve("all", 10), model=exp, backend="native", mode="lockstep",
                   episodes=args.episodes, seed=args.seed, horizon=args.horizon)
    rr = run(spec, log_path=str(out / "demo_log.jsonl"))
    args.json, args.dump_final, args.plot = str(out / "demo.json"), None, str(out / "demo_final.png")
    report(spec, rr, args)
    from swarmform.hil_sim.replay import write_replay

    gif = out / "demo_episode.gif"  # the first episode (triangular), 60 frames of its 300 ticks
    write_replay(out / "demo_log.jsonl", gif, shape="triangular", episode=0, seed=args.seed, max_frames=60)
    wrote = [args.plot, gif, args.json, out / "demo_log.jsonl"]
    free_running(args, exp, spec, steps)
    if args.switch:
        wrote.append(switching(args, exp, out))
    print(f"wrote {', '.join(map(str, wrote))}; demo took {time.monotonic() - t0:.0f} s")
    print(next_steps(args.model, exp), flush=True)
    return 0


def free_running(args, exp: Path, lockstep, steps: int) -> None:
    """The same boards and episodes on their own clocks, in emulated time (runtime/free_local.py):
    the free-running figure beside the lockstep one."""
    from swarmform.runtime.free_local import free_team_rows

    print(f"[4/{steps}] the same boards and episodes on their own clocks, in emulated time: crystals off by "
          "up to +-2 %, random phases, the boards' phase lock, the world in 10 steps a tick", flush=True)
    t0 = time.monotonic()
    rows = free_team_rows(exp, 10, lockstep.templates, args.episodes, args.seed, horizon=args.horizon)
    cols = ("succ@0.25d", "worst_robot", "match_d", "coll_per_n")
    print(f"{'shape':15s} {'succ@0.25d':>11s} {'worst robot':>11s} {'match_d':>11s} {'coll/N':>11s}")
    for name, m in [*rows, ("mean", {c: sum(r[c] for _, r in rows) / len(rows) for c in cols})]:
        print(f"{name:15s} " + " ".join(f"{m[c]:11.3f}" for c in cols))
    print(f"free-running, native boards, emulated time: {len(rows) * args.episodes} episodes in "
          f"{time.monotonic() - t0:.0f} s (docs/free-running.md)", flush=True)


def switching(args, exp: Path, out: Path) -> Path:
    """Step 5: one episode that changes formation mid-run; the SHAPE command goes into board 0 and
    the boards' own radio flood carries it (runtime/switching.py).  Returns the GIF it writes."""
    from swarmform.hil_sim.replay import write_replay
    from swarmform.runtime.run import RunSpec, run
    from swarmform.runtime.switching import describe, parse_switch

    start, switches = parse_switch(args.switch, 10)
    print(f"[5/5] formation switching: {args.switch} (command into board 0, spread by the boards' radio)",
          flush=True)
    spec = RunSpec(n=10, templates=[start], model=exp, backend="native", mode="lockstep", episodes=1,
                   seed=args.seed, switches=switches)
    log = out / "demo_switch_log.jsonl"
    rr = run(spec, log_path=str(log))
    print(describe(rr.episodes[0]["switches"]))
    res = rr.results[0]
    print(f"end of the episode (tick {spec.horizon}) on {res.template.name}: "
          f"match_d {res.metrics['match_d']:.3f} d, "
          f"contacts {rr.episodes[0]['collisions']}")
    gif = out / "demo_switch.gif"
    write_replay(log, gif, episode=0, seed=args.seed, max_frames=90)
    return gif


def next_steps(model: str, exp: Path) -> str:
    """What to try after the demo: the same model measured, compiled, stressed and built for a board."""
    f32 = exp.with_name("n10-f32")
    return "\n".join([
        "next, try:",
        f"  swarmform eval --model {model} --shape all            # the full BENCHMARK protocol",
        f"  swarmform export --model {model} --quant f32 --out {f32} && swarmform verify {f32}",
        f"  swarmform run --boards 10 --model {exp} --switch {SWITCH} --loss 0.2   # switching, lossy radio",
        f"  swarmform replay {exp.with_name('demo_log.jsonl')} --shape circular --out circular.gif",
        f"  swarmform firmware build --target rp2040 --policy {exp} --out {exp.with_name('fw-rp2040')}",
    ])
