"""The compiled policy's footprint per target and scheme, and the activation-width measurement.

For each scheme the model is exported (timed), then firmware/core + the generated policy_model.c
are compiled for each target with its cross compiler when one is installed
(arm-none-eabi-gcc: rp2040, rp2350; xtensa-esp32-elf-gcc: esp32; riscv64-unknown-elf-gcc:
esp32c3), else with the host's gcc -Os (the 'compiler' column says which).  Columns: weight
bytes (the const arrays), code bytes (text + the kernels' own tables), static RAM (data + bss:
0 by design, every buffer is the caller's), working RAM (what a board holds for one tick:
inputs, neighbours' messages, GRU state, policy_work_t), MACs per tick at K_MAX neighbours, and
flash / RAM as a share of the policy's budget on that target (see export/footprint.py).

The second table is why int8 stores int16 activations: the same integer pipeline, Python
reference, with int16 and with int8 stored activations, against torch on held-out rollouts.

    python bench/export.py --model runs/n10/model.pt [--calib 8]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from swarmform.export import footprint
from swarmform.export.commands import export
from swarmform.export.errors import ScaleOverflowError
from swarmform.export.quantize import quantize
from swarmform.export.reference import IntReference
from swarmform.export.rollout import PARITY_SEED_BASE, reference_step, rollouts
from swarmform.export.verify import ref_tick
from swarmform.hil_sim.templates import resolve
from swarmform.spec.limits import SCHEMES
from swarmform.spec.world import horizon_for
from swarmform.toolchain.targets import TARGETS
from swarmform.trainer.checkpoint import load_model


def footprint_table(model: str, calib: int) -> list[str]:
    actor, _ = load_model(model)
    macs = footprint.macs_per_tick(actor.hidden)
    rows = [f"{'target':<9}{'scheme':<7}{'compiler':<26}{'weights B':>10}{'code B':>8}{'static RAM':>11}"
            f"{'work RAM B':>11}{'MACs/tick':>10}{'flash %':>8}{'RAM %':>7}"]
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        for scheme in SCHEMES:
            d = Path(tmp) / scheme
            t0 = time.perf_counter()
            export(model, scheme, d, "host", calib, log=lambda *_: None)
            times[scheme] = time.perf_counter() - t0
            ram = footprint.working_ram(actor.hidden, scheme)
            for target, t in TARGETS.items():
                s = footprint.object_sizes(d, scheme, target)
                comp = s["compiler"] + ("" if s["cross"] or target == "host" else " (host stand-in)")
                flash = "-" if not t.flash else f"{100 * (s['weights'] + s['code']) / t.flash:.1f}"
                ram_pct = "-" if not t.ram else f"{100 * (ram + s['static_ram']) / t.ram:.1f}"
                rows.append(f"{target:<9}{scheme:<7}{comp:<26}{s['weights']:>10}{s['code']:>8}"
                            f"{s['static_ram']:>11}{ram:>11}{macs:>10}{flash:>8}{ram_pct:>7}")
    rows.append("export wall time (calibration included for int8, --calib "
                f"{calib}): " + ", ".join(f"{k} {v:.1f} s" for k, v in times.items()))
    return rows


def width_table(model: str, calib: int) -> list[str]:
    from swarmform.export.rollout import calibrate

    actor, meta = load_model(model)
    n = int(meta["n_train"])
    tpl = resolve("all", n)
    ranges = calibrate(actor, n, tpl, calib, horizon_for(n))
    batches = list(rollouts(actor, n, tpl, 8, PARITY_SEED_BASE, horizon_for(n), every=25))
    refs = [reference_step(actor, b).action.numpy() for b in batches]
    rows = [f"{'stored activations':<20}{'mean |da|':>11}{'p99 |da|':>11}{'max |da|':>11}"]
    for abits in (16, 8):
        try:
            qm = quantize(actor, "int8", ranges, abits=abits)
        except ScaleOverflowError as exc:
            rows.append(f"int{abits:<17}does not fit: {exc}")
            continue
        ref = IntReference(qm)
        errs = []
        for b, want in zip(batches, refs, strict=True):
            act, _ = ref_tick(ref, qm.fracs, b, ref.quantize_state(b.h.numpy()))
            errs.append(np.abs(act / 2.0 ** qm.fracs["state"] - want))
        e = np.concatenate(errs).reshape(-1)
        rows.append(f"int{abits:<17}{e.mean():>11.2e}{np.percentile(e, 99):>11.2e}{e.max():>11.2e}")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--calib", type=int, default=8)
    args = ap.parse_args()
    torch.set_num_threads(1)
    print("\n".join(footprint_table(args.model, args.calib)))
    print()
    print("int8 scheme, action error against torch float on held-out rollouts (Python reference):")
    print("\n".join(width_table(args.model, args.calib)))


if __name__ == "__main__":
    main()
