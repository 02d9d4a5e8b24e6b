"""Command handlers of the learning room: teacher, train, eval, plot (their options: trainer/options.py)."""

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
from swarmform.spec.flags import command_line, config_values

from .checkpoint import load_model
from .options import TrainOptions
from .policy import ActorPolicy
from .teacher import SpringTeacher


def cmd_teacher(args) -> int:
    templates = resolve(args.shape, args.n)
    spec = spec_from_args(args)
    teacher = SpringTeacher(args.variant)
    results = run_protocol(teacher, templates, spec, label=teacher.name)
    report(args, results, spec, teacher.name)
    return 0


def resolve_many(spec: str, n: int) -> list[Template]:
    out: list[Template] = []
    for part in spec.split(","):
        out += resolve(part.strip(), n)
    return out


def train_command(args) -> str:
    """The command line that reproduces this run, recorded in the model file and its card: every
    option of TrainOptions that is given."""
    return command_line("swarmform train", args, TrainOptions)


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
        cfg = BCConfig(**config_values(args, TrainOptions, "bc"))  # the options given; the rest BCConfig's
        run_bc(out, args.n, templates, cfg, resume=args.resume, meta={"command": command})
    if args.stage in ("ppo", "all"):
        from .mappo import PPOConfig, run_ppo

        if not bc_best.exists():
            print(f"swarmform train: error: {bc_best}: no BC checkpoint to refine (run --stage bc)",
                  file=sys.stderr)
            return 2
        cfg = PPOConfig(**config_values(args, TrainOptions, "ppo"))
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
    policy, teacher = ActorPolicy(actor), SpringTeacher(meta.get("teacher", "thesis"))
    label = "model"
    if getattr(args, "safety", "off") == "on":  # the boards' safety layer after both (trainer/safety.py)
        from .safety import SafePolicy

        policy, teacher, label = SafePolicy(policy), SafePolicy(teacher), "model+safety"
    model = run_protocol(policy, templates, spec, label=label)
    extra = {}
    if spec.clock != "free":  # the teacher has no boards: it reads the world every step
        ref = run_protocol(teacher, templates, spec, label=teacher.name)
        extra = {teacher.name: [r.metrics for r in ref]}
    report(args, model, spec, label, extra=extra)
    if args.card:
        write_card(args.card, args.model, meta, format_table(n, model, spec, label, extra))
    return 0



def _lineage_lines(meta: dict) -> list[str]:
    """The card's account of a fine-tune: what it started from (recorded in the file, since the init
    path may hold another model by now) and what its episodes added."""
    added = [what for on, what in (
        (meta.get("switch"), "a formation switch halfway through every episode (`--switch`)"),
        (meta.get("random_shapes"), f"{meta.get('random_shapes')} of the episodes on random achiral shapes "
                                    "(`--random-shapes`)"),
        (meta.get("safety"), "the safety layer in the world (`--safety on`)"),
        (meta.get("radio") == "random", "randomised radios (`--radio random`)")) if on]
    base, qa = meta.get("init_from"), meta.get("quant_aware")
    lines = []
    if meta.get("init") and (base or added):
        line = f"- fine-tuned from `{meta['init']}`"
        if base:
            wall = base.get("train_wall_s")
            bqa = base.get("quant_aware") or {}
            line += (f" (weights sha256 {base['hash']}, trained by `{base.get('command', '?')}`"
                     + ("" if wall is None else f" in {wall / 60:.1f} min")
                     + (f", then `{bqa['command']}`" if bqa.get("command") else "") + ")")
        lines.append(line + (" with " + "; ".join(added) if added else ""))
    if isinstance(qa, dict) and qa.get("command"):
        wall = qa.get("train_wall_s")
        lines.append(f"- then onto the int8 weight grid: `{qa['command']}`"
                     + ("" if wall is None else f" ({wall / 60:.1f} min)"))
    return lines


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
             f"- weights sha256 {meta['hash']}",
             *_lineage_lines(meta), "",
             "Measured with `swarmform eval` (full BENCHMARK protocol, deterministic policy):", "",
             "```", table, "```", ""]
    Path(path).write_text("\n".join(lines))


STAGES = (("bc", "tab:blue", "BC (DAgger)", "loss", "BC loss"),
          ("ppo", "tab:orange", "PPO (MAPPO)", "return", "PPO mean episode return"))


def curves_figure(recs: list[dict]):
    """Training curves of a run's history records: every stage, each in its own colour, shaded span."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    signal = {"bc": axes[0], "ppo": axes[0].twinx()}
    lines = []
    for stage, colour, name, key, ylabel in STAGES:
        rs = [r for r in recs if r.get("stage") == stage]
        if not rs:
            continue
        t = [r["time"] / 60 for r in rs]
        for ax in axes:
            ax.axvspan(min(t), max(t), color=colour, alpha=0.07, lw=0)
            ax.text((min(t) + max(t)) / 2, 1.01, name, color=colour, ha="center", va="bottom",
                    transform=ax.get_xaxis_transform(), fontsize=7, fontweight="bold")
        lines += signal[stage].plot(t, [r.get(key, float("nan")) for r in rs], color=colour,
                                    label=ylabel)
        signal[stage].set_ylabel(ylabel, color=colour)
        ev = [r for r in rs if "succ@0.25d" in r]
        te = [r["time"] / 60 for r in ev]
        axes[1].plot(te, [r["succ@0.25d"] for r in ev], "o-", color=colour, ms=4,
                     label=f"{stage}: succ@0.25d")
        axes[1].plot(te, [r["succ@0.4d"] for r in ev], "x--", color=colour, label=f"{stage}: succ@0.4d")
        axes[2].plot(te, [r["match_d"] for r in ev], "o-", color=colour, ms=4, label=f"{stage}: match_d")
    if lines:  # the twin axes share one legend, so both stages are named in it
        axes[0].legend(lines, [ln.get_label() for ln in lines], fontsize=7, loc="upper right")
    axes[1].set_ylim(-0.03, 1.03)
    axes[1].set_ylabel("fraction of validation episodes")
    axes[2].set_ylabel("match_d [d = 45 mm]")
    titles = ("training signal per iteration", "validation success (held-out seeds)",
              "validation match_d (lower is better)")
    for k, (ax, title) in enumerate(zip(axes, titles, strict=True)):
        ax.set_xlabel("training wall time [min]")
        ax.set_title(title, fontsize=10, pad=16)
        if k:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def cmd_plot(args) -> int:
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
    fig = curves_figure(recs)
    dest = Path(args.out) if args.out else run / "curves.png"
    fig.savefig(dest, dpi=110)
    plt.close(fig)
    print(dest)
    return 0
