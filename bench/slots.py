"""The slot handshake on the boards (firmware/core/handshake.c) under radio loss: how often every robot
claims the right slot, and in how many rounds, with no one to correct a claim.

For each team size and loss, episodes 0..K-1 of seed 0 (the starts `swarmform eval` and `run` use):
N native boards (the board core's host build) get their EPISODE and shape and run the handshake on
the episode's radio (hil_sim.radio.handshake_lost: each chunk its own loss draw, a finished board's
answers included), carried by runtime/handshake_relay.py in steps of 10 ms (a round times out after
HANDSHAKE_ROUND_MS = 200 ms, 20 steps).  "right" counts the episodes where every claim is the rank
the world computes; "duplicates" those where two robots claim one slot; "provisional" those where
some board claimed on a table short of codes; "conflicts" the chunks in which a board heard its own
claim from another robot; "revisions" the times a claim changed once made.  Rounds: the highest
round a board reached (a board's round ends when every neighbour it has heard sent again, or at
its timeout); time: until every board's claim was final.  "twin" says whether trainer/handshake.py,
the batched twin the batched world runs, gave every board the same slot, round and final.

    python bench/slots.py [--n 10,21] [--loss 0,0.2,0.5,0.9] [--episodes 100] [--export DIR]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from swarmform.hil_sim.radio import RadioConfig, handshake_lost
from swarmform.hil_sim.server import EpisodeServer
from swarmform.hil_sim.templates import builtin
from swarmform.runtime.handshake_relay import relay_handshake, start_frames
from swarmform.spec.link_timing import HANDSHAKE_STEP_MS as STEP_MS
from swarmform.toolchain.board_lib import Board, native_lib
from swarmform.trainer.handshake import ROUND_STEPS, run_handshake

REPO = Path(__file__).resolve().parents[1]
MAX_STEPS = 20_000  # 200 s of handshake: far past any row's worst


def episode(lib, n: int, loss: float, e: int) -> dict:
    """One episode's handshake on the C boards, and the twin's on the same draws."""
    cfg = RadioConfig(loss=loss)
    srv = EpisodeServer(builtin("hexagonal", n), 0, e, 1, radio=cfg)
    boards = [Board(lib, i, 50) for i in range(n)]
    for i, b in enumerate(boards):
        for w in start_frames(n, i, srv.latent(i), srv.shape_points(), 0):
            b.feed(w, 0)
    lost = None if loss <= 0 else (lambda k: handshake_lost(cfg, n, 0, e, k))
    run = relay_handshake(boards, srv.radio.in_range, lost, max_steps=MAX_STEPS)
    twin = run_handshake(np.asarray([[srv.latent(i)[0] for i in range(n)]], dtype=np.float32),
                         srv.radio.in_range[None], None if lost is None else (lambda _e, k: lost(k)),
                         ROUND_STEPS, MAX_STEPS)
    r = run.reports
    same = (twin.slot[0].tolist() == run.claims and twin.final[0].tolist() == [x["finished"] for x in r]
            and twin.rounds[0].tolist() == [x["round"] for x in r])
    got = [c for c in run.claims if c is not None]
    return {"right": run.claims == srv.slots.tolist(), "dup": len(got) - len(set(got)) > 0,
            "prov": any(x["provisional"] for x in r), "conflicts": sum(x["conflicts"] for x in r),
            "revisions": sum(x["revisions"] for x in r), "rounds": run.rounds,
            "s": run.steps * STEP_MS / 1000, "frames": run.frames, "twin": same}


def build_export(model: Path) -> Path:
    """The f32 export of `model` in a temporary folder (the boards' policy; the handshake does not use it)."""
    from swarmform.export.commands import export

    out = Path(tempfile.mkdtemp(prefix="bench_slots_export_")) / "f32"
    export(model, "f32", out, "host", 4, False, log=lambda *_: None)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", default="10,21", help="team sizes")
    ap.add_argument("--loss", default="0,0.2,0.5,0.9", help="radio loss probabilities")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--export", type=Path, default=None,
                    help="an export folder (default: the f32 export of models/n10.pt)")
    args = ap.parse_args(argv)
    lib = native_lib(args.export or build_export(REPO / "models" / "n10.pt"))
    print(f"slot handshake on the boards' C, {args.episodes} episodes per row, seed 0; "
          f"steps of {STEP_MS} ms, "
          f"a round's timeout {ROUND_STEPS * STEP_MS} ms\n")
    print("| N | loss | right | duplicates | provisional | conflicts | revisions | rounds mean | rounds max "
          "| time mean s | time max s | chunks mean | twin equal | wall s |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|", flush=True)
    for n in (int(x) for x in args.n.split(",")):
        for loss in (float(x) for x in args.loss.split(",")):
            t0 = time.perf_counter()
            rows = [episode(lib, n, loss, e) for e in range(args.episodes)]
            col = {k: np.array([r[k] for r in rows]) for k in rows[0]}
            print(f"| {n} | {loss:g} | {int(col['right'].sum())}/{len(rows)} | {int(col['dup'].sum())} | "
                  f"{int(col['prov'].sum())} | {int(col['conflicts'].sum())} | "
                  f"{int(col['revisions'].sum())} | "
                  f"{col['rounds'].mean():.2f} | {col['rounds'].max()} | {col['s'].mean():.2f} | "
                  f"{col['s'].max():.2f} | {col['frames'].mean():.0f} | "
                  f"{int(col['twin'].sum())}/{len(rows)} | "
                  f"{time.perf_counter() - t0:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
