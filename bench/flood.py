"""The SHAPE flood of formation switching through the boards' own radio relays (firmware/core/shape.c):
a team of native boards (runtime/local.py, lockstep, the world's radio), the command into board 0
`lead` ticks before the switch; how many boards switched at the stated tick, and how late the last.

    python bench/flood.py [--n 21,100] [--loss 0,0.5] [--lead 1,default] [--model models/n28.pt]

With --lead 1 every board is late by the time the flood takes to reach it: the last board's lateness
is the flood's time.  "default" is runtime/switching.py lead_for(N).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from swarmform.export.commands import export
from swarmform.hil_sim.server import EpisodeServer, RadioConfig
from swarmform.hil_sim.templates import builtin
from swarmform.models import DIR as MODELS
from swarmform.runtime.engine import open_engine
from swarmform.runtime.local import run_local
from swarmform.runtime.switching import Switch, lead_for

AT = 100  # the switch tick: the team has formed its first shape by then


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", default="21,100", help="team sizes")
    ap.add_argument("--loss", default="0,0.5", help="radio loss probabilities")
    ap.add_argument("--lead", default="1,default", help="ticks between the command and the switch")
    ap.add_argument("--model", default=str(MODELS / "n28.pt"), help="the policy (the flood does not use it)")
    args = ap.parse_args(argv)
    print("| N | loss | lead | boards switched by the tick | late boards | the last, ticks late | wall s |")
    print("|---:|---:|---:|---:|---:|---:|---:|", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        exp = Path(tmp) / "f32"
        export(args.model, "f32", exp, "host", 1, False, log=lambda *a: None)
        for n in (int(x) for x in args.n.split(",")):
            for loss in (float(x) for x in args.loss.split(",")):
                for lead in args.lead.split(","):
                    lead_n = lead_for(n) if lead == "default" else int(lead)
                    t0 = time.perf_counter()
                    engines = [open_engine("native", exp, i, 5000) for i in range(n)]
                    server = EpisodeServer(builtin("hexagonal", n), 0, 0, AT + 60,
                                           radio=RadioConfig(loss=loss))
                    _, st = run_local(server, engines, switches=[Switch(AT, builtin("triangular", n))],
                                      lead=lead_n)
                    r = st["switches"][0]
                    late = sum(1 for t in r["switched"].values() if t > AT)
                    print(f"| {n} | {loss:g} | {lead_n} | {r['boards_switched'] - late}/{n} | {late} | "
                          f"{r['late_max']} | {time.perf_counter() - t0:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
