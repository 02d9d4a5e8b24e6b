"""The compiler room's command-line options: `export`, `verify` and `quant-aware`.

`quant-aware`'s options are the fields of QATConfig (one flag each, its comment the help; spec/flags.py).
The config lives here, not in export/quant_aware.py, because that module imports torch and `swarmform`
builds its parser from this one on every call.
"""

from __future__ import annotations

from dataclasses import dataclass

from swarmform.spec.flags import add_fields
from swarmform.toolchain.targets import TARGETS


@dataclass
class QATConfig:
    model: str = "models/n10.pt"  # the trained float model file: the starting point and the teacher
    envs: int = 32  # parallel episodes per rollout (every training shape in each rollout)
    horizon: int | None = None  # steps per rollout (BENCHMARK's horizon for the team size by default)
    iterations: int = 20  # rollouts; each is followed by `epochs` passes of gradient steps over it
    epochs: int = 1  # passes over the latest rollout per iteration
    chunk: int = 20  # BPTT chunk length (steps unrolled from a recorded GRU state)
    # whose recorded GRU state a chunk starts from: "student" (its own, as in closed loop) or "teacher"
    # (the float model's: the student then also learns to act like it from the float model's state, what
    # verify's per-tick parity check feeds it)
    chunk_start: str = "teacher"
    batch_episodes: int = 16  # episodes per gradient step (all their robots)
    lr: float = 1e-4  # Adam; the start is already good: a small step keeps it there (3e-4 already wanders)
    lr_final_frac: float = 0.1  # lr decays linearly to lr_final_frac * lr over the run
    clip_grad: float = 1.0  # global gradient-norm clip, as BC
    alpha_spring: float = 0.0  # weight of dagger.bc_loss against the spring teacher (0: pure distillation)
    alpha_cos: float = 0.2  # bc_loss's direction-cosine weight (read only when alpha_spring > 0)
    radio: str | None = None  # off | random (trainer.radio_mix); None: as the model was trained (meta)
    held_out: bool = True  # measure the action gap on validation seeds (fixed episodes) every iteration
    keep_best: bool = True  # save the iteration (or the untrained start) with the lowest held-out gap
    eval_episodes: int = 16  # validation episodes per shape of the snapped result, stored in meta (0: skip)
    seed: int = 0  # chunk order


def add_export_arguments(p) -> None:
    p.add_argument("--model", required=True, help="a model file written by `swarmform train`")
    p.add_argument("--quant", required=True, choices=["f32", "w8a32", "int8"],
                   help="f32: float; w8a32: int8 weights, float activations; int8: integer only")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--target", default="host", choices=list(TARGETS),
                   help="checks the model against this board's flash and RAM budget")
    p.add_argument("--calib", type=int, default=32,
                   help="closed-loop episodes whose activation ranges calibrate int8 (default 32)")
    p.add_argument("--force", action="store_true",
                   help="overwrite a folder holding another export (another model, scheme or target) "
                        "or files that are no part of an export")


def add_verify_arguments(p) -> None:
    p.add_argument("dir")
    p.add_argument("--seeds", type=int, default=5, help="closed loop: seeds per shape")
    p.add_argument("--episodes", type=int, default=None, help="closed loop: per seed (BENCHMARK's)")
    p.add_argument("--horizon", type=int, default=None, help="closed loop: steps (BENCHMARK's)")
    p.add_argument("--parity-episodes", type=int, default=8,
                   help="held-out rollout episodes whose ticks feed the parity checks")
    p.add_argument("--skip-closed-loop", action="store_true")
    p.add_argument("--json", default=None, help="write the report as JSON")


def add_quant_aware_arguments(p) -> None:
    """The run folder, then one option per QATConfig field."""
    p.description = "Quantization-aware fine-tuning (QAT) onto the int8 export grid, top to bottom."
    p.add_argument("--out", required=True, help="run folder (qat_last.pt, train.log, model.pt)")
    p.add_argument("--resume", action="store_true", help="continue from <out>/qat_last.pt")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    add_fields(p, QATConfig, show_default=True)
