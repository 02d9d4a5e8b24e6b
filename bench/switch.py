"""Formation switching in the batched world (hil_sim/switching.py): for every ordered pair of shapes,
form the first for the benchmark horizon, command the second into robot 0 lead_for(N) ticks before
that (the boards' SHAPE flood carries it, trainer/shape_flood.py), and count the steps from the
switch label to succ@0.25d on it.

    python bench/switch.py --model models/n10.pt [--n 10] [--shapes all] [--seeds 1] [--episodes 64]
        [--after 300] [--threads 1] [--safety off|on] [--loss 0] [--lead TICKS]

Prints one row per pair (with the fraction of boards the flood reached only after the label) and
the pairs' minimum of "within" (the issue's bar: >= 0.95 in 300 steps).
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time

import torch

from swarmform.hil_sim.benchmark import EvalSpec
from swarmform.hil_sim.radio import RadioConfig
from swarmform.hil_sim.switching import format_switches, run_switch
from swarmform.hil_sim.templates import resolve
from swarmform.trainer.checkpoint import load_model
from swarmform.trainer.policy import ActorPolicy
from swarmform.trainer.safety import SafePolicy


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="a trained actor (.pt)")
    ap.add_argument("--n", type=int, default=None, help="team size (default: the model's training N)")
    ap.add_argument("--shapes", default="all", help="comma-separated shapes (names or JSON files)")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--episodes", type=int, default=64, help="episodes per seed")
    ap.add_argument("--after", type=int, default=300, help="steps run after the command")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--safety", default="off", choices=["on", "off"],
                    help="on: the boards' safety layer after the policy (trainer/safety.py)")
    ap.add_argument("--loss", type=float, default=0.0,
                    help="radio loss per frame and receiver (0: every message in its tick, no radio)")
    ap.add_argument("--lead", type=int, default=None,
                    help="ticks the command goes out ahead of the switch label (default lead_for(N))")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    actor, meta = load_model(args.model)
    n = args.n or int(meta["n_train"])
    shapes = [t for s in args.shapes.split(",") for t in resolve(s, n)]
    spec = EvalSpec(n, seeds=args.seeds, episodes=args.episodes,
                    radio=RadioConfig(loss=args.loss) if args.loss > 0 else None)
    t0, cpu0 = time.perf_counter(), time.process_time()
    results = []
    for a, b in itertools.permutations(shapes, 2):
        policy = SafePolicy(ActorPolicy(actor)) if args.safety == "on" else ActorPolicy(actor)
        results.append(run_switch(policy, a, b, spec, after=args.after, lead=args.lead))
        print(f"  {a.label} -> {b.label}: within {results[-1].within:.3f}", file=sys.stderr, flush=True)
    print(format_switches(n, results, spec, args.after))
    print(f"min within over pairs: {min(r.within for r in results):.3f}; "
          f"wall {time.perf_counter() - t0:.0f} s, "
          f"cpu {time.process_time() - cpu0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
