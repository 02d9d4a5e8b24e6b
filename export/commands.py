"""Command handlers of the compiler room: `swarmform export` and `swarmform verify`."""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import time
from pathlib import Path

from swarmform.hil_sim.templates import BUILTIN, ShapeError, builtin, resolve
from swarmform.spec.features import CONTRACT_VERSION, EDGE_DIM, K_MAX, NODE_DIM
from swarmform.spec.limits import TEAM_MAX
from swarmform.spec.world import horizon_for
from swarmform.toolchain import manifest as manifest_io
from swarmform.toolchain.onnx_stages import STAGES, manifest_entry
from swarmform.toolchain.targets import TARGETS
from swarmform.trainer import contract_c
from swarmform.trainer.actor import ARCH
from swarmform.trainer.checkpoint import load_model

from . import codegen, footprint, onnx_graph
from .errors import ExportError, OutputFolderError
from .quantize import ACT_BITS, HEADROOM, quantize
from .rollout import CALIB_SEED_BASE, calibrate
from .verify import arrays_hash

OWN_FILES = (contract_c.FILE, "policy_model.h", "policy_model.c", manifest_io.FILE, "model.pt",
             *(st.file for st in STAGES.values()))


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# what an export leaves beside its own files: the temporaries of an interrupted write
_OWN_TEMPS = (manifest_io.FILE + ".tmp", "model.pt.tmp")


def _listing(names: list[str], most: int = 5) -> str:
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


def check_output_folder(out: Path, model_hash: str, force: bool, scheme: str | None = None,
                        target: str | None = None) -> None:
    """Refuse, unless --force, a folder that holds anything but this very export: another model's
    export, this model in another scheme or for another target, files of unknown origin, or files
    that are no part of an export.  A missing or empty folder, and a folder holding the same export
    (same model, scheme and target: re-exported in place), are fine."""
    if out.exists() and not out.is_dir():
        raise OutputFolderError(f"{out}: exists and is not a folder")
    if force or not out.exists():
        return
    advice = "use another folder or --force to overwrite"
    names = sorted(p.name for p in out.iterdir())
    foreign = [f + ("/" if (out / f).is_dir() else "") for f in names
               if f not in OWN_FILES and f != manifest_io.FILE and f not in _OWN_TEMPS]
    if foreign:
        raise OutputFolderError(f"{out}: holds {_listing(foreign)}, which no export writes; {advice}")
    if not names:
        return
    if not (out / manifest_io.FILE).exists():
        found = [f for f in OWN_FILES if f in names]
        raise OutputFolderError(f"{out}: holds {_listing(found)} but no manifest.json (an export of "
                                f"unknown origin); {advice}")
    try:
        old = manifest_io.read(out)
    except manifest_io.ManifestError as exc:
        raise OutputFolderError(f"{exc}; {advice}") from None
    if old.model_hash != model_hash:
        raise OutputFolderError(f"{out}: already holds the export of another model "
                                f"({old.model_hash[:12]}, this one is {model_hash[:12]}); {advice}")
    was = (old.doc.get("scheme"), old.doc.get("target"))
    if scheme is not None and target is not None and was != (scheme, target):
        raise OutputFolderError(f"{out}: already holds the {was[0]} export for {was[1]} of this model "
                                f"(this one is {scheme} for {target}); {advice}")


def _templates(meta: dict, n: int):
    """The model's training shapes (user shape files may have moved: fall back to the builtins)."""
    try:
        return [t for s in meta.get("shapes") or BUILTIN for t in resolve(str(s), n)]
    except ShapeError:
        return [builtin(s, n) for s in BUILTIN]


def export(model: str | Path, scheme: str, out: str | Path, target: str = "host", calib: int = 32,
           force: bool = False, log=print) -> dict:
    t0 = time.perf_counter()
    out = Path(out)
    actor, meta = load_model(model)  # architecture, contract version, NaN/Inf, hash: ModelFileError
    check_output_folder(out, meta["hash"], force, scheme, target)
    budget = footprint.check_budget(target, actor.hidden, scheme)  # before anything slow
    n = int(meta.get("n_train") or 10)
    templates = _templates(meta, n)
    quant: dict = {"act_bits": ACT_BITS if scheme == "int8" else None}
    ranges = None
    if scheme == "int8":
        if calib < 1:
            raise ExportError(f"--calib {calib}: the int8 scheme needs at least one calibration episode")
        horizon = horizon_for(n)
        t_cal = time.perf_counter()
        ranges = calibrate(actor, n, templates, calib, horizon)
        quant.update(headroom=HEADROOM, calib={"episodes": calib, "seed_base": CALIB_SEED_BASE,
                                               "horizon": horizon, "n": n,
                                               "shapes": [t.name for t in templates],
                                               "seconds": round(time.perf_counter() - t_cal, 2)},
                     ranges=ranges)
    qm = quantize(actor, scheme, ranges)
    if qm.weight_bytes != budget["weight_bytes"]:
        raise AssertionError(f"footprint.weight_bytes {budget['weight_bytes']} != {qm.weight_bytes}")
    if scheme == "int8":
        quant["formats"] = {k: f"Q{v}" for k, v in qm.fracs.items()}
    quant["arrays_sha256"] = arrays_hash(qm.arrays)
    macs = footprint.macs_per_tick(actor.hidden)
    info = {"hash": meta["hash"], "contract_version": CONTRACT_VERSION, "target": target,
            "hidden": actor.hidden, "macs": macs}

    out.mkdir(parents=True, exist_ok=True)
    (out / manifest_io.FILE).unlink(missing_ok=True)  # a half-written folder must never look finished
    (out / contract_c.FILE).write_text(contract_c.header())
    (out / "policy_model.h").write_text(codegen.header(qm, info))
    (out / "policy_model.c").write_text(codegen.source(qm, info))
    onnx_meta = {"model_hash": meta["hash"], "contract_version": str(CONTRACT_VERSION),
                 "k_max": str(K_MAX), "arch": ARCH}
    onnx_graph.save(onnx_graph.build(actor, onnx_meta), out)
    src = Path(model)
    if src.resolve() != (out / "model.pt").resolve():
        shutil.copyfile(src, out / "model.pt")
    elem = 2 if scheme == "int8" else 4
    manifest = {
        "scheme": scheme,
        "target": target,
        "model": {"file": "model.pt", "source": str(src.resolve()), "hash": meta["hash"], "arch": ARCH,
                  "contract_version": CONTRACT_VERSION, "n_train": n,
                  "shapes": [t.name for t in templates], "stage": meta.get("stage"),
                  "iteration": meta.get("iteration")},
        "dims": {"hidden": actor.hidden, "node_dim": NODE_DIM, "edge_dim": EDGE_DIM, "n_max": TEAM_MAX,
                 "k_max": K_MAX, "act_dim": 2},
        "messages": {"m0": {"len": actor.hidden, "bytes": actor.hidden * elem},
                     "m1": {"len": actor.hidden, "bytes": actor.hidden * elem}},
        "macs_per_tick": macs, "macs_at_k": K_MAX,
        "sizes": {"weight_bytes": qm.weight_bytes, "working_ram_bytes": budget["working_ram_bytes"],
                  **({"flash_budget": budget["flash_budget"], "ram_budget": budget["ram_budget"]}
                     if "flash_budget" in budget else {})},
        "arrays": {k: {"dtype": str(a.dtype), "shape": list(a.shape), "bytes": int(a.nbytes)}
                   for k, a in qm.arrays.items()},
        "quant": quant,
        "onnx": {"stages": manifest_entry(), "weights": "float32 (the checkpoint's)",
                 "opset": onnx_graph.OPSET},
        "files": {f: _sha(out / f) for f in OWN_FILES if f != manifest_io.FILE},
        "export_seconds": None,
    }
    manifest["export_seconds"] = round(time.perf_counter() - t0, 2)
    manifest = manifest_io.write(out, manifest)
    log(f"exported {meta['hash'][:16]} as {scheme} for {target} -> {out}")
    log(f"  weights {qm.weight_bytes} B, working RAM per tick {budget['working_ram_bytes']} B, "
        f"{macs} MACs per tick at K_MAX = {K_MAX}")
    if scheme == "int8":
        log("  formats: " + " ".join(f"{k}=Q{v}" for k, v in qm.fracs.items()))
    if not TARGETS[target].fpu and scheme != "int8":
        log(f"  note: {target} has no FPU; {scheme} runs in software float there (int8 is integer-only)")
    log(f"  files: {', '.join(OWN_FILES)}; {manifest['export_seconds']:.1f} s")
    return manifest


def torch_threads(n: int | None = 1) -> None:
    """Export, verify, eval, teacher, run and the demo run small batches (one tick of a few boards):
    torch's thread pool only adds synchronisation there, and on a loaded 2-core machine it costs 20x
    (measured: the demo's int8 export 80-188 s with 2 threads, 4.4 s with 1).  `--threads N` asks
    for more; None leaves torch's default."""
    if n is None:
        return
    if n < 1:
        raise ExportError(f"--threads {n}: must be >= 1")
    import torch

    torch.set_num_threads(n)


def cmd_export(args) -> int:
    torch_threads(getattr(args, "threads", 1))
    export(args.model, args.quant, args.out, args.target, args.calib, args.force)
    return 0


def cmd_verify(args) -> int:
    from .verify import verify

    torch_threads(getattr(args, "threads", 1))
    rep = verify(Path(args.dir), seeds=args.seeds, episodes=args.episodes, horizon=args.horizon,
                 parity_episodes=args.parity_episodes, closed_loop=not args.skip_closed_loop)
    print(rep.text())
    if args.json:
        Path(args.json).write_text(json.dumps(rep.doc, indent=2) + "\n")
    sys.stdout.flush()
    return 0 if rep.ok else 1
