"""`swarmform verify DIR`: prove an export computes what was trained, on one input and in closed loop.

Checks, each with its bound (a broken bound makes verify exit 1):
  1. onnxruntime vs torch, stage by stage on recorded rollout inputs: max |action diff| <= 1e-5;
  2. the host-built C vs torch, whole ticks (the C's own messages exchanged between boards, the
     GRU state from the torch rollout): max |action diff| <= 1e-4 for f32; for w8a32 and int8
     the error distribution is reported (it is quantization, not a bug), and the C must match
     the scheme's own Python reference (int8: bit for bit);
  3. closed loop, the BENCHMARK protocol on the model's N and the four shapes, the compiled C
     policy beside the float torch policy on the same seeds: mean succ@0.25d within 0.01.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from swarmform.hil_sim.benchmark import EvalSpec, format_table, run_protocol
from swarmform.hil_sim.progress import progress as bar
from swarmform.hil_sim.scoring import mean_row
from swarmform.hil_sim.templates import resolve
from swarmform.spec.world import horizon_for
from swarmform.toolchain import manifest as manifest_io
from swarmform.toolchain.host import PolicyLib
from swarmform.toolchain.onnx_stages import STAGES, OnnxStages
from swarmform.trainer.checkpoint import load_model
from swarmform.trainer.observe import observe
from swarmform.trainer.policy import ActorPolicy

from .errors import ArtefactError
from .quantize import EDGE_BITS, quantize
from .reference import reference_for
from .rollout import PARITY_SEED_BASE, BoardBatch, per_board, reference_step, rollouts

ONNX_BOUND = 1e-5
C_F32_BOUND = 1e-4
SUCC_BOUND = 0.01
PARITY_EVERY = 25  # record every 25th tick of the parity rollouts


def arrays_hash(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name, a in arrays.items():
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


# ---- running the C on boards --------------------------------------------------------------------
def to_fixed(x: np.ndarray, frac: int, bits: int = 16) -> np.ndarray:
    """A feature as the int8 scheme's boards hold it: round(x 2^frac), saturated to `bits` signed
    bits (node features int16; edges int32 of EDGE_BITS, obs_quantize_edge)."""
    top = 2 ** (bits - 1) - 1
    q = np.clip(np.rint(np.asarray(x, np.float64) * 2.0**frac), -top, top)
    return q.astype(np.int16 if bits <= 16 else np.int32)


def c_tick(lib: PolicyLib, fracs: dict[str, int] | None, b: BoardBatch, h: np.ndarray):
    """One tick of every board of a batch, the C's messages exchanged as the radio would.

    h is in the scheme's state type; returns (action as float, new h in the scheme's type).
    """
    node, edge, mask, nbr = b.node.numpy(), b.edge.numpy(), b.mask.numpy(), b.nbr.numpy()
    if lib.scheme == "int8":
        node, edge = to_fixed(node, fracs["node"]), to_fixed(edge, fracs["edge"], EDGE_BITS)
    keep = mask[..., None]
    m0 = lib.stage_a(node)
    m1 = lib.stage_b(m0, np.where(keep, m0[nbr], 0), edge, mask)
    act, h = lib.stage_c(m1, np.where(keep, m1[nbr], 0), edge, mask, h)
    if lib.scheme == "int8":
        return act.astype(np.float64) / 32768.0, h
    return act.astype(np.float64), h


def ref_tick(ref, fracs, b: BoardBatch, h: np.ndarray):
    """c_tick with the scheme's Python reference in place of the C."""
    node, edge, mask, nbr = b.node.numpy(), b.edge.numpy(), b.mask.numpy(), b.nbr.numpy()
    if fracs is not None:
        node, edge = ref.quantize_node(node), ref.quantize_edge(edge)
    keep = mask[..., None]
    m0 = ref.stage_a(node)
    m1 = ref.stage_b(m0, np.where(keep, m0[nbr], 0), edge, mask)
    act, h = ref.stage_c(m1, np.where(keep, m1[nbr], 0), edge, mask, h)
    return act, h


def by_stage(actor, qm, batches, refs) -> dict[str, dict[str, float]]:
    """The scheme's error split by where it arises, on the parity inputs (Python references, which
    equal the C): each stage alone, fed torch's own inputs in the scheme's encoding; and, for int8,
    the weights' share (w8a32, the same int8 weights with float activations, whole tick)."""
    ref = reference_for(qm)
    f = getattr(ref, "f", None)  # int8: the Q formats
    enc = (lambda x, key: np.rint(np.asarray(x, np.float64) * 2.0 ** f[key])) if f else (lambda x, key: x)
    dec = (lambda x, key: np.asarray(x, np.float64) / 2.0 ** f[key]) if f else (lambda x, key: x)
    errs = {k: [] for k in ("stage a: m0", "stage b: m1", "stage c: GRU state", "stage c: action")}
    weights_only = []
    w8 = reference_for(quantize(actor, "w8a32")) if qm.scheme == "int8" else None
    for b, r in zip(batches, refs, strict=True):
        node, edge, mask = b.node.numpy(), b.edge.numpy(), b.mask.numpy()
        if f:
            node, edge = ref.quantize_node(node), ref.quantize_edge(edge)
        m0 = ref.stage_a(node)
        errs["stage a: m0"].append(dec(m0, "msg0") - r.m0.numpy())
        m0_t, m1_t = enc(r.m0.numpy(), "msg0"), enc(r.m1.numpy(), "msg1")
        keep = mask[..., None]
        m1 = ref.stage_b(m0_t, np.where(keep, m0_t[b.nbr.numpy()], 0), edge, mask)
        errs["stage b: m1"].append(dec(m1, "msg1") - r.m1.numpy())
        h = ref.quantize_state(b.h.numpy()) if f else b.h.numpy().astype(np.float64)
        act, h_out = ref.stage_c(m1_t, np.where(keep, m1_t[b.nbr.numpy()], 0), edge, mask, h)
        errs["stage c: GRU state"].append(dec(h_out, "state") - r.h_out.numpy())
        errs["stage c: action"].append(dec(act, "state") - r.action.numpy())
        if w8 is not None:
            a8, _ = ref_tick(w8, None, b, b.h.numpy().astype(np.float64))
            weights_only.append(a8 - r.action.numpy())
    out = {k: _dist(np.concatenate(v)) for k, v in errs.items()}
    if w8 is not None:
        out["weights alone (w8a32), whole tick"] = _dist(np.concatenate(weights_only))
    return out


class CPolicy:
    """The compiled C policy as a benchmark-protocol policy (trainer.policy.ActorPolicy's
    interface): features from swarmform.trainer.observe, then the three C stages per robot."""

    def __init__(self, lib: PolicyLib, fracs: dict[str, int] | None = None, name: str | None = None):
        self.lib, self.fracs = lib, fracs
        self.name = name or f"C {lib.scheme}"
        self.h: np.ndarray | None = None

    def reset(self, world) -> None:
        self.h = np.zeros((world.episodes * world.n, self.lib.hidden), self.lib.dtype)

    def act(self, world) -> torch.Tensor:
        b = per_board(world, observe(world), torch.zeros(world.episodes, world.n, self.lib.hidden))
        act, self.h = c_tick(self.lib, self.fracs, b, self.h)
        return torch.as_tensor(act, dtype=world.dtype).reshape(world.episodes, world.n, 2)


# ---- the report ---------------------------------------------------------------------------------
@dataclass
class Check:
    name: str
    value: float
    bound: float | None  # None: reported, not bounded
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.bound is None or self.value <= self.bound


@dataclass
class Report:
    scheme: str
    checks: list[Check] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)
    doc: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    def text(self) -> str:
        out = list(self.lines)
        out.append("bounds:")
        for c in self.checks:
            verdict = "report" if c.bound is None else ("PASS" if c.ok else "FAIL")
            bound = "" if c.bound is None else f" (bound {c.bound:g})"
            detail = "  " + c.detail if c.detail else ""
            out.append(f"  [{verdict:>6}] {c.name}: {c.value:.3g}{bound}{detail}")
        out.append("verify: " + ("all bounds hold" if self.ok else "BOUND BROKEN"))
        return "\n".join(out)


def _dist(err: np.ndarray) -> dict[str, float]:
    e = np.abs(err).reshape(-1)
    return {"max": float(e.max()), "mean": float(e.mean()), "p50": float(np.percentile(e, 50)),
            "p99": float(np.percentile(e, 99)), "p99.9": float(np.percentile(e, 99.9))}


def _fmt_dist(d: dict[str, float]) -> str:
    return "  ".join(f"{k} {v:.2e}" for k, v in d.items())


SOURCES = ("policy_contract.h", "policy_model.h", "policy_model.c")  # what the host C build reads


def check_folder(folder: Path) -> manifest_io.Manifest:
    """Every file verify reads, there and readable, before any check runs: a broken folder is bad
    input (exit 2, one line naming the file), never a broken bound (exit 1) or a traceback."""
    if not folder.is_dir():
        raise ArtefactError(f"{folder}: no such folder (verify takes a `swarmform export` folder)")
    manifest = manifest_io.read(folder)  # missing, not JSON, another format_version: ManifestError
    for name in SOURCES:
        if not (folder / name).is_file():
            raise ArtefactError(f"{folder / name}: no such file (an export folder holds "
                                f"{', '.join(SOURCES)}; export the model again)")
    for stage in STAGES:
        manifest.onnx_stage(stage)  # names a missing .onnx file
    _ = manifest.model_file  # names a missing model file
    return manifest


def verify(folder: Path, seeds: int = 5, episodes: int | None = None, horizon: int | None = None,
           parity_episodes: int = 8, closed_loop: bool = True, progress: bool = True) -> Report:
    folder = Path(folder)
    manifest = check_folder(folder)
    man = manifest.doc
    actor, meta = load_model(manifest.model_file)  # a corrupt model.pt: ModelFileError
    if meta["hash"] != man["model"]["hash"]:
        raise ArtefactError(f"{folder}: model.pt has hash {meta['hash'][:12]}, the manifest says "
                            f"{man['model']['hash'][:12]}")
    scheme = man["scheme"]
    rep = Report(scheme)
    n = int(man["model"]["n_train"])
    templates = resolve("all", n)
    rep.lines.append(f"verify {folder}: model {meta['hash'][:16]} scheme {scheme}, N = {n}")

    # the scheme's own Python reference, rebuilt and checked against the exported arrays
    fracs = None
    ranges = man["quant"].get("ranges")
    qm = quantize(actor, scheme, ranges)
    if arrays_hash(qm.arrays) != man["quant"]["arrays_sha256"]:
        raise ArtefactError(f"{folder}: re-quantizing model.pt does not give the exported arrays "
                            f"(manifest arrays_sha256 differs)")
    if scheme == "int8":
        fracs = qm.fracs
    ref = reference_for(qm)

    # recorded inputs: held-out float closed-loop rollouts, every PARITY_EVERY-th tick
    t0 = time.perf_counter()
    per_tpl = -(-horizon_for(n) // PARITY_EVERY)  # recorded ticks per template
    batches = list(bar(rollouts(actor, n, templates, parity_episodes, PARITY_SEED_BASE, horizon_for(n),
                                every=PARITY_EVERY), total=len(templates) * per_tpl,
                       desc="verify parity inputs", unit="tick", disable=not progress))
    refs = [reference_step(actor, b) for b in batches]
    boards = sum(b.size for b in batches)
    rep.lines.append(f"parity inputs: {len(batches)} ticks x boards = {boards} board-ticks from "
                     f"{parity_episodes} held-out episodes (seeds {PARITY_SEED_BASE}..), "
                     f"{time.perf_counter() - t0:.1f} s")

    # 1. onnxruntime, stage by stage with torch's inputs
    ort = OnnxStages(manifest, check=True)  # onnx.checker on load
    worst = {"m0": 0.0, "m1": 0.0, "action": 0.0, "h_out": 0.0}
    for b, r in bar(zip(batches, refs, strict=True), total=len(batches), desc="verify onnxruntime",
                    unit="tick", disable=not progress):
        m0 = ort.stage_a(b.node.numpy())
        m1 = ort.stage_b(r.m0.numpy(), b.gather(r.m0).numpy(), b.edge.numpy(), b.mask.numpy())
        act, h = ort.stage_c(r.m1.numpy(), b.gather(r.m1).numpy(), b.edge.numpy(), b.mask.numpy(),
                             b.h.numpy())
        for k, got, want in (("m0", m0, r.m0), ("m1", m1, r.m1), ("action", act, r.action),
                             ("h_out", h, r.h_out)):
            worst[k] = max(worst[k], float(np.abs(got - want.numpy()).max()))
    rep.checks.append(Check("onnxruntime vs torch, max |action diff|", worst["action"], ONNX_BOUND,
                            f"(m0 {worst['m0']:.1e}, m1 {worst['m1']:.1e}, h {worst['h_out']:.1e})"))

    # 2. the host-built C, whole ticks
    lib = PolicyLib(folder)
    if lib.model_hash != meta["hash"] or lib.scheme != scheme:
        raise ArtefactError(f"{folder}: policy_model.c is for model {lib.model_hash[:12]} "
                            f"({lib.scheme}), the manifest says {meta['hash'][:12]} ({scheme})")
    errs, ref_err = [], 0.0
    for b, r in bar(zip(batches, refs, strict=True), total=len(batches), desc="verify host C",
                    unit="tick", disable=not progress):
        h = b.h.numpy()
        if scheme == "int8":
            h = ref.quantize_state(h).astype(np.int16)
        act, _ = c_tick(lib, fracs, b, h)
        errs.append(act - r.action.numpy())
        ract, _ = ref_tick(ref, fracs, b, h.astype(np.int64) if scheme == "int8" else h.astype(np.float64))
        if scheme == "int8":
            ref_err = max(ref_err, float(np.abs(act * 32768.0 - ract).max()))  # in LSB
        else:
            ref_err = max(ref_err, float(np.abs(act - ract).max()))
    dist = _dist(np.concatenate(errs))
    rep.doc["c_vs_torch"] = dist
    rep.lines.append(f"C ({scheme}) vs torch float, |action diff| over {boards} board-ticks x 2: "
                     + _fmt_dist(dist))
    rep.checks.append(Check(f"C {scheme} vs torch, max |action diff|", dist["max"],
                            C_F32_BOUND if scheme == "f32" else None))
    if scheme == "int8":
        rep.checks.append(Check("C int8 vs Python integer reference, max |diff| in LSB", ref_err, 0.0))
    else:
        rep.checks.append(Check(f"C {scheme} vs float64 reference on the same weights, max |diff|",
                                ref_err, C_F32_BOUND))
    rep.doc["parity"] = {"onnx": worst, "c_vs_reference": ref_err, "board_ticks": boards}
    if scheme != "f32":
        rep.doc["by_stage"] = by_stage(actor, qm, batches, refs)
        rep.lines.append("where the error comes from (each stage fed torch's inputs, its output against "
                         "torch's; max / mean |diff|):")
        for name, d in rep.doc["by_stage"].items():
            rep.lines.append(f"  {name:<34} max {d['max']:.2e}  mean {d['mean']:.2e}")

    # 3. closed loop
    if closed_loop:
        spec = EvalSpec(n, seeds=seeds, episodes=episodes, horizon=horizon)
        t0 = time.perf_counter()
        torch_res = run_protocol(ActorPolicy(actor), templates, spec, progress, label="verify torch")
        t_torch = time.perf_counter() - t0
        t0 = time.perf_counter()
        c_res = run_protocol(CPolicy(lib, fracs), templates, spec, progress, label=f"verify C {scheme}")
        t_c = time.perf_counter() - t0
        rows_t = [r.metrics for r in torch_res]
        label = f"C {scheme}"
        rep.lines.append("closed loop (BENCHMARK protocol), compiled C policy beside float torch:")
        rep.lines.append(format_table(n, c_res, spec, label, extra={"torch float": rows_t}))
        deltas = [c.metrics["succ@0.25d"] - t["succ@0.25d"] for c, t in zip(c_res, rows_t, strict=True)]
        mean_c = mean_row([r.metrics for r in c_res])["succ@0.25d"]
        mean_t = mean_row(rows_t)["succ@0.25d"]
        per_shape = ", ".join(f"{r.template.name} {d:+.3f}" for r, d in zip(c_res, deltas, strict=True))
        rep.lines.append(f"succ@0.25d C - torch per shape: {per_shape}; wall: torch {t_torch:.0f} s, "
                         f"C {t_c:.0f} s")
        rep.checks.append(Check(f"closed loop |mean succ@0.25d C {scheme} - torch|", abs(mean_c - mean_t),
                                SUCC_BOUND, f"(C {mean_c:.3f}, torch {mean_t:.3f})"))
        rep.doc["closed_loop"] = {"spec": {"n": n, "seeds": spec.seeds, "episodes": spec.episodes,
                                           "horizon": spec.horizon},
                                  "c": [{"shape": r.template.name, **r.metrics} for r in c_res],
                                  "torch": [{"shape": r.template.name, **m}
                                            for r, m in zip(torch_res, rows_t, strict=True)]}
    rep.doc["checks"] = [{"name": c.name, "value": c.value, "bound": c.bound, "ok": c.ok}
                         for c in rep.checks]
    rep.doc["ok"] = rep.ok
    return rep
