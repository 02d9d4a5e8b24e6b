"""The learning room's command-line options: `teacher`, `train`, `eval` and `plot`.

`train`'s options are the fields of TrainOptions: its parser, the command line recorded in the model
file and its card (trainer/commands.py train_command), and which BCConfig / PPOConfig fields each
option fills (cmd_train) are all read from them (spec/flags.py).  Torch-free: `swarmform` builds its
parser from this module on every call.
"""

from __future__ import annotations

from dataclasses import dataclass

from swarmform.hil_sim.options import add_protocol_arguments, add_radio_arguments
from swarmform.spec.channel import PRESETS
from swarmform.spec.flags import add_fields, flag


def _on(value: str) -> bool:
    return value == "on"


@dataclass(kw_only=True)
class TrainOptions:
    """`swarmform train`'s options, in --help order.  None: unset, the config's own default applies."""

    n: int = flag()
    shapes: str = flag("all", help="comma-separated shapes or JSON files, or 'all'")
    out: str = flag(help="run folder (logs, checkpoints)")
    stage: str = flag("all", choices=["bc", "ppo", "all"])
    resume: bool = flag(False, action="store_true", help="continue from the folder's last checkpoint")
    bc_iterations: int | None = flag(None, sets={"bc": "iterations"})
    ppo_iterations: int | None = flag(None, sets={"ppo": "iterations"})
    envs: int | None = flag(None, help="parallel episodes per rollout", sets={"bc": "envs", "ppo": "envs"})
    horizon: int | None = flag(None, help="rollout length (default: BENCHMARK's)",
                               sets={"bc": "horizon", "ppo": "horizon"})
    eval_episodes: int | None = flag(None, sets={"bc": "eval_episodes", "ppo": "eval_episodes"})
    threads: int | None = flag(None, help="torch threads (default: torch's)")
    radio: str | None = flag(
        None, choices=["off", "random"], sets={"bc": "radio"},
        help="BC rollouts: every message fresh (off, default), or each episode its own radio "
             "(loss, latency, jitter, clock phases) and every other rollout noisy sensing")
    channel: str | None = flag(
        None, choices=list(PRESETS), sets={"bc": "channel"},
        help="BC rollouts and validation on one shared radio channel (spec/channel.py: airtime, "
             "collisions, layer windows); ideal (default): none")
    init: str | None = flag(None, help="BC starts from this model file (fine-tuning)", sets={"bc": "init"})
    random_shapes: float | None = flag(
        None, metavar="FRACTION", sets={"bc": "random_shapes"},
        help="BC: this fraction of each rollout's episodes on fresh random achiral shapes "
             "(hil_sim/templates.py random_achiral), the rest on --shapes")
    switch: bool = flag(False, action="store_true", sets={"bc": "switch"},
                        help="BC: every episode is told another shape halfway through (formation switching)")
    safety: str | None = flag(
        None, choices=["on", "off"], sets={"bc": "safety"}, to=_on,
        help="BC: the world executes the safety layer's filtered actions (trainer/safety.py); validation too")
    lr: float | None = flag(None, help="BC learning rate (default 1e-3)", sets={"bc": "lr"})
    beta_warmup: int | None = flag(
        None, sets={"bc": "beta_warmup"},
        help="BC iterations over which the teacher's share goes 1 -> 0 (0: the actor drives)")


def add_teacher_arguments(p) -> None:
    add_protocol_arguments(p)
    p.add_argument("--variant", default="thesis", choices=["thesis", "weighted", "placement"],
                   help="thesis: eqs. 3.4-3.8 exactly; weighted: springs scaled by (d/D)^2; placement: "
                   "the boards agree on where the template sits and trade slots with neighbours, then drive "
                   "to their slot's point (trainer/placement.py)")
    add_radio_arguments(p)  # the placement teacher's boards talk over it; the spring teachers read none


def add_train_arguments(p) -> None:
    add_fields(p, TrainOptions)


def add_eval_arguments(p) -> None:
    p.add_argument("--model", required=True)
    add_protocol_arguments(p, n_default=None)
    p.add_argument("--card", default=None, help="write a Markdown model card with the measured table")
    p.add_argument("--safety", default="off", choices=["on", "off"],
                   help="on: the boards' safety layer filters every action of the model and of the "
                        "teacher (trainer/safety.py, the batched form of firmware/core/safety.c; `swarmform "
                        "run` has it on by default); off (the benchmark's default): the policy as trained")
    p.add_argument("--clock", default="world", choices=["world", "free"],
                   help="free: every board on its own crystal (+-2 %%, a random phase, the phase lock), the "
                        "world in steps of a tenth of a tick, each action applied from the instant it "
                        "lands (trainer/free_time.py, the batched form of `swarmform run --clock free`); "
                        "the teacher row is then left out")
    add_radio_arguments(p)


def add_plot_arguments(p) -> None:
    p.add_argument("run")
    p.add_argument("--out", default=None, help="PNG path (default: RUN/curves.png)")
