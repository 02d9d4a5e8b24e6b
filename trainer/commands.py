"""Command handlers of the learning room: teacher, train, eval, plot."""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import torch

from swarmform.hil_sim.benchmark import format_table, run_protocol
from swarmform.hil_sim.commands import report, spec_from_args
from swarmform.hil_sim.templates import Template, resolve

from .checkpoint import load_model
from .policy import ActorPolicy
from .teacher import SpringTeacher


def cmd_teacher(args) -> int:
    templates = resolve(args.shape, args.n)
    spec = spec_from_args(args)
    teacher = SpringTeacher(args.variant)
    results = run_protocol(teacher, templates, spec)
    report(args, results, spec, teacher.name)
    return 0


def resolve_many(spec: str, n: int) -> list[Template]:
    out: list[Template] = []
    for part in spec.split(","):
        out += resolve(part.strip(), n)
    return out


def train_command(args) -> str:
    """The command line that reproduces this run, recorded in the model file and its card."""
    parts = ["swarmform train", f"--n {args.n}", f"--shapes {args.shapes}", f"--out {args.out}",
             f"--stage {args.stage}"]
    for flag in ("bc_iterations", "ppo_iterations", "envs", "horizon", "eval_episodes", "threads"):
        value = getattr(args, flag)
        if value is not None:
            parts.append(f"--{flag.replace('_', '-')} {value}")
    if args.resume:
        parts.append("--resume")
    return " ".join(parts)


def cmd_train(args) -> int:
    from .dagger import BCConfig, run_bc

    if args.threads:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    templates = resolve_many(args.shapes, args.n)
    command = train_command(args)
    t0 = time.time()
    bc_best = out / "bc_best.pt"
    if args.stage in ("bc", "all"):
        cfg = BCConfig()
        for field, value in (("iterations", args.bc_iterations), ("envs", args.envs),
                             ("horizon", args.horizon), ("eval_episodes", args.eval_episodes)):
            if value is not None:
                setattr(cfg, field, value)
        run_bc(out, args.n, templates, cfg, resume=args.resume, meta={"command": command})
    if args.stage in ("ppo", "all"):
        from .mappo import PPOConfig, run_ppo

        if not bc_best.exists():
            print(f"swarmform train: error: {bc_best}: no BC checkpoint to refine (run --stage bc)",
                  file=sys.stderr)
            return 2
        cfg = PPOConfig()
        for field, value in (("iterations", args.ppo_iterations), ("envs", args.envs),
                             ("horizon", args.horizon), ("eval_episodes", args.eval_episodes)):
            if value is not None:
                setattr(cfg, field, value)
        run_ppo(out, args.n, templates, bc_best, cfg, resume=args.resume, meta={"command": command})
    # the shipped model is the better of the two stages on validation
    best = bc_best
    ppo_best = out / "ppo_best.pt"
    if ppo_best.exists():
        from .common import selection_score

        score = {p: selection_score(load_model(p)[1]["valid"]) for p in (bc_best, ppo_best)}
        best = max(score, key=score.get)
    if best.exists():
        shutil.copyfile(best, out / "model.pt")
        print(f"model: {out / 'model.pt'} (from {best.name}); this call took {time.time() - t0:.0f} s")
    return 0


def cmd_eval(args) -> int:
    actor, meta = load_model(args.model)
    n = args.n or int(meta["n_train"])
    args.n = n
    templates = resolve(args.shape, n)
    spec = spec_from_args(args)
    model = run_protocol(ActorPolicy(actor), templates, spec)
    teacher = SpringTeacher(meta.get("teacher", "thesis"))
    ref = run_protocol(teacher, templates, spec)
    extra = {teacher.name: [r.metrics for r in ref]}
    report(args, model, spec, "model", extra=extra)
    if args.card:
        write_card(args.card, args.model, meta, format_table(n, model, spec, "model", extra))
    return 0


def write_card(path, model_path, meta: dict, table: str) -> None:
    wall = meta.get("train_wall_s")
    lines = [f"# Model card: {Path(model_path).name}", "",
             f"- trained for N = {meta['n_train']} on {', '.join(meta['shapes'])}; stage {meta['stage']}"
             f" (best validation checkpoint, iteration {meta['iteration']}); teacher {meta['teacher']}",
             f"- command: `{meta.get('command', '?')}`",
             f"- training wall time on this machine (2 CPU cores): "
             f"{'?' if wall is None else f'{wall / 60:.1f} min'}",
             f"- architecture {meta['arch']}, hidden {meta['hidden']}, observation contract "
             f"v{meta['contract_version']} (N_max {meta['n_max']}, K_max {meta['k_max']})",
             f"- weights sha256 {meta['hash']}", "",
             "Measured with `swarmform eval` (full BENCHMARK protocol, deterministic policy):", "",
             "```", table, "```", ""]
    Path(path).write_text("\n".join(lines))


def cmd_plot(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = Path(args.run)
    hist = run / "history.jsonl"
    try:
        recs = [json.loads(line) for line in hist.read_text().splitlines() if line.strip()]
    except OSError as exc:
        print(f"swarmform plot: error: {hist}: {exc.strerror}", file=sys.stderr)
        return 2
    # runs resumed before wall time was carried across restarts start again at 0: keep time monotonic
    offset, prev = 0.0, 0.0
    for r in recs:
        if r["time"] + offset < prev:
            offset = prev
        r["time"] += offset
        prev = r["time"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    signal = {"bc": axes[0], "ppo": axes[0].twinx()}
    for stage, colour in (("bc", "tab:blue"), ("ppo", "tab:orange")):
        rs = [r for r in recs if r.get("stage") == stage]
        if not rs:
            continue
        t = [r["time"] / 60 for r in rs]
        key = "loss" if stage == "bc" else "return"
        signal[stage].plot(t, [r.get(key, float("nan")) for r in rs], color=colour, label=f"{stage} {key}")
        signal[stage].set_ylabel(f"{stage} {key}", color=colour)
        ev = [r for r in rs if "succ@0.25d" in r]
        te = [r["time"] / 60 for r in ev]
        axes[1].plot(te, [r["succ@0.25d"] for r in ev], "o-", color=colour, label=f"{stage} succ@0.25d")
        axes[1].plot(te, [r["succ@0.4d"] for r in ev], "x--", color=colour, label=f"{stage} succ@0.4d")
        axes[2].plot(te, [r["match_d"] for r in ev], "o-", color=colour, label=f"{stage} match_d")
    for ax, title in zip(axes, ("training signal", "validation success", "validation match_d"),
                         strict=True):
        ax.set_xlabel("wall time [min]")
        ax.set_title(title)
        ax.legend(fontsize=7)
    fig.tight_layout()
    dest = Path(args.out) if args.out else run / "curves.png"
    fig.savefig(dest, dpi=110)
    print(dest)
    return 0
