"""Shapes a model never saw: random achiral shapes of a held-out seed (hil_sim/templates.py
random_achiral; training draws its random shapes from seeds 1,000,000 on, validation from 500,000),
plus any JSON shape files, scored by the benchmark protocol beside the placement teacher.

    python bench/shapes.py --model models/n10.pt [--n 10] [--count 8] [--seed 7] [--files a.json,b.json]
        [--seeds 1] [--episodes 32] [--safety off|on|both] [--threads 1]

Prints the BENCHMARK table over the held-out shapes (every one achiral, so every one in the mean).
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

from swarmform.hil_sim.benchmark import EvalSpec, format_table, run_protocol
from swarmform.hil_sim.templates import random_shapes, resolve
from swarmform.trainer.checkpoint import load_model
from swarmform.trainer.policy import ActorPolicy
from swarmform.trainer.safety import SafePolicy
from swarmform.trainer.teacher import SpringTeacher


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--n", type=int, default=None, help="team size (default: the model's training N)")
    ap.add_argument("--count", type=int, default=8, help="random achiral shapes")
    ap.add_argument("--seed", type=int, default=7, help="their seed (training uses 1,000,000 on)")
    ap.add_argument("--files", default="", help="comma-separated JSON shape files to add")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--episodes", type=int, default=32, help="per seed")
    ap.add_argument("--safety", default="off", choices=["off", "on", "both"])
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    actor, meta = load_model(args.model)
    n = args.n or int(meta["n_train"])
    shapes = random_shapes(n, args.count, args.seed)
    shapes += [t for f in args.files.split(",") if f for t in resolve(f, n)]
    spec = EvalSpec(n, seeds=args.seeds, episodes=args.episodes)
    t0, cpu0 = time.perf_counter(), time.process_time()
    for on in {"off": [False], "on": [True], "both": [False, True]}[args.safety]:
        wrap = SafePolicy if on else (lambda p: p)
        model = run_protocol(wrap(ActorPolicy(actor)), shapes, spec, progress=False)
        teacher = run_protocol(wrap(SpringTeacher("placement")), shapes, spec, progress=False)
        label = "model+safety" if on else "model"
        print(format_table(n, model, spec, label, {"teacher-placement" + ("+safety" if on else ""):
                                                   [r.metrics for r in teacher]}))
        print()
    print(f"{args.model}: {len(shapes)} held-out shapes; wall {time.perf_counter() - t0:.0f} s, "
          f"cpu {time.process_time() - cpu0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
