"""The safety layer's bars (trainer/safety.py, the batched form of firmware/core/safety.c): the
model with and without it, on a clean radio and at 20 % loss, the benchmark's four shapes.

    python bench/safety.py --model models/n10.pt [--n 10] [--seeds 1] [--episodes 64] [--loss 0,0.2]

One row per (radio, safety layer): mean succ@0.25d, worst robot and coll/N over the shapes, then the
per-shape succ@0.25d / coll/N; the last column is the succ@0.25d lost to the layer.
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

from swarmform.hil_sim.benchmark import EvalSpec, in_mean, run_protocol
from swarmform.hil_sim.radio import RadioConfig
from swarmform.hil_sim.scoring import mean_row
from swarmform.hil_sim.templates import resolve
from swarmform.trainer.checkpoint import load_model
from swarmform.trainer.policy import ActorPolicy
from swarmform.trainer.safety import SafePolicy, safe_radius


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--n", type=int, default=None, help="team size (default: the model's training N)")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--episodes", type=int, default=64, help="per seed")
    ap.add_argument("--loss", default="0,0.2", help="radio loss probabilities")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    actor, meta = load_model(args.model)
    n = args.n or int(meta["n_train"])
    shapes = resolve("all", n)
    print(f"{args.model}, N = {n}: {args.seeds} seed(s) x {args.episodes} episodes per shape, keep-out "
          f"radius {1000 * safe_radius():.1f} mm; means over the achiral shapes")
    print(f"{'radio':<10}{'safety':<8}{'succ@0.25d':>11}{'worst':>8}{'coll/N':>8}  per shape (succ / coll/N)"
          f"{'':<26}{'lost':>6}")
    for loss in (float(x) for x in args.loss.split(",")):
        spec = EvalSpec(n, seeds=args.seeds, episodes=args.episodes,
                        radio=RadioConfig(loss=loss) if loss else None)
        raw = None
        for on in (False, True):
            t0 = time.perf_counter()
            policy = SafePolicy(ActorPolicy(actor)) if on else ActorPolicy(actor)
            res = run_protocol(policy, shapes, spec, progress=False)
            keep = in_mean(res)
            m = mean_row([r.metrics for r, k in zip(res, keep, strict=True) if k])
            raw = m if raw is None else raw
            per = " ".join(f"{r.metrics['succ@0.25d']:.3f}/{r.metrics['coll_per_n']:.2f}" for r in res)
            lost = f"{raw['succ@0.25d'] - m['succ@0.25d']:>6.3f}" if on else f"{'':>6}"
            print(f"{f'loss {loss:g}':<10}{'on' if on else 'off':<8}{m['succ@0.25d']:>11.3f}"
                  f"{m['worst_robot']:>8.3f}{m['coll_per_n']:>8.3f}  {per:<50}{lost}  "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
