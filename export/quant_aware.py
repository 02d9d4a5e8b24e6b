"""Quantization-aware fine-tuning (QAT) onto the int8 export grid, top to bottom.

The grid is export.quantize.weight_grid's: every linear weight symmetric int8 per output row, a_dst and
a_src one row each, and each attention layer's edge term folded to u_a = U^T a_edge (one row of
EDGE_DIM).  Biases stay float.  From a trained model file this module makes a model file whose
weights lie exactly on that grid (up to float32 rounding), so exporting it loses nothing to weight
rounding, while its actions stay those of the original float model:

  1. `qat_forward` is Actor.forward (batched form) with every grid weight fake-quantized: the forward
     pass uses the dequantized grid value, the backward pass treats the rounding as the identity
     (straight-through estimator); the score's edge term is e . fq(U^T a_edge), as the board computes it.
  2. Each iteration rolls out the fake-quant student in hil_sim's World on the training templates and
     runs the frozen original float actor (the teacher) alongside, with its own GRU state (and, with a
     radio, its own message history), on the student's trajectory: every visited state gets the label
     "what the float model would do here" (DAgger-style distillation; the student is judged on the
     states its own rounding leads to).
  3. It trains on chunks of `chunk` steps (as trainer.dagger.train_epoch), each unrolled from the GRU
     state the teacher (default) or the student recorded at its start, loss = MSE(tanh(mu_student),
     tanh(mu_teacher)), optionally plus a small trainer.dagger.bc_loss against the spring teacher.
     After every iteration the action gap is measured on fixed validation episodes (held out from
     training); the iteration with the lowest gap is kept (the untrained start included).
  4. At the end `snap` puts the kept float weights exactly on the grid, and the snapped actor is
     saved with the original model file's metadata plus `quant_aware`.
A run folder holds qat_last.pt (resume point, written atomically every iteration), train.log,
history.jsonl and model.pt (the snapped model).

    swarmform quant-aware --model models/n10.pt --out runs/qat_n10 [--resume]
"""

from __future__ import annotations

import argparse
import copy
import sys
from collections import defaultdict
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from swarmform.hil_sim.robustness import NOISE
from swarmform.hil_sim.templates import Template, resolve
from swarmform.hil_sim.world import World
from swarmform.spec.world import horizon_for
from swarmform.trainer.actor import ATTENTION_SLOPE, Actor
from swarmform.trainer.checkpoint import atomic_save, expected_fields, load_model, save_model, weights_hash
from swarmform.trainer.common import TRAIN_SEED_BASE, VALID_SEED_BASE, RunLog, mixed_templates, validate
from swarmform.trainer.contract import with_age
from swarmform.trainer.dagger import bc_loss, unroll_chunk
from swarmform.trainer.held_copies import HeldCopies, MessageHistory
from swarmform.trainer.observe import body_velocity, observe
from swarmform.trainer.radio_mix import sample_radios
from swarmform.trainer.teacher import teacher_action

from .options import QATConfig, add_quant_aware_arguments
from .quantize import ATTENTION, LINEAR, dequantize_rows, weight_grid

QMAX = 127  # symmetric int8: q in -127..127 (export.quantize.quantize_rows)
GRID = "int8-per-row"


# ---- 1. fake quantization ---------------------------------------------------------------------
def fq_rows(w: torch.Tensor) -> torch.Tensor:
    """w (rows, ...) -> its per-row int8 grid value in the forward pass, the identity in the backward.

    The scale max|row| / 127 is recomputed from the current weights at every call and detached: the
    row's largest weight always lies exactly on its grid (q = +-127), so the scale has no rounding error
    of its own to learn, and a gradient through it would only let the grid chase the weights; with the
    plain identity the weights move to where their rounded values work.  The clip never bites (every
    |w / scale| <= 127 by construction), so the identity is exact straight-through.
    """
    flat = w.reshape(w.shape[0], -1)
    top = flat.detach().abs().amax(dim=1, keepdim=True)
    scale = torch.where(top > 0, top / QMAX, torch.ones_like(top))
    grid = torch.clamp(torch.round(flat.detach() / scale), -QMAX, QMAX) * scale
    return (flat + (grid - flat).detach()).reshape(w.shape)


def fq_vector(v: torch.Tensor) -> torch.Tensor:
    """One vector as one grid row (a_dst, a_src, u_a)."""
    return fq_rows(v.unsqueeze(0)).squeeze(0)


def fake_quant_weights(actor: Actor) -> dict[str, torch.Tensor]:
    """torch weight name -> fake-quantized weight, plus '<gat>.u_a' (the folded edge score row)."""
    p = dict(actor.named_parameters())
    out = {w: fq_rows(p[w]) for _, w, _ in LINEAR}
    for _, mod in ATTENTION:
        out[f"{mod}.a_dst"] = fq_vector(p[f"{mod}.a_dst"])
        out[f"{mod}.a_src"] = fq_vector(p[f"{mod}.a_src"])
        # fold with the float U, as weight_grid does: the board's u_a is quantized from U^T a_edge
        out[f"{mod}.u_a"] = fq_vector(p[f"{mod}.u.weight"].T @ p[f"{mod}.a_edge"])
    return out


def _dense(actor: Actor, w: dict, name: str, x: torch.Tensor) -> torch.Tensor:
    """A Linear layer with its grid weight and its float bias (biases stay float on the board too)."""
    return F.linear(x, w[f"{name}.weight"], actor.get_parameter(f"{name}.bias"))


def _receive(w: dict, mod: str, m_own, m_nbr, edge, mask) -> torch.Tensor:
    """EdgeGAT.receive with grid weights; the edge score term is e . fq(U^T a_edge)."""
    q = F.linear(edge, w[f"{mod}.u.weight"])
    own = (m_own * w[f"{mod}.a_dst"]).sum(-1, keepdim=True)
    score = F.leaky_relu(own + (m_nbr * w[f"{mod}.a_src"]).sum(-1) + (edge * w[f"{mod}.u_a"]).sum(-1),
                         ATTENTION_SLOPE)
    score = score.masked_fill(~mask, -1e30)
    alpha = torch.softmax(score, dim=-1) * mask.to(score.dtype)
    return F.elu(m_own + (alpha.unsqueeze(-1) * (m_nbr + q)).sum(-2))


def _gru(actor: Actor, w: dict, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """The actor's GRUCell with grid weights, over any leading shape (as Actor.stage_c)."""
    g = actor.gru
    params = {"weight_ih": w["gru.weight_ih"], "weight_hh": w["gru.weight_hh"], "bias_ih": g.bias_ih,
              "bias_hh": g.bias_hh}
    lead = x.shape[:-1]
    out = torch.func.functional_call(g, params, (x.reshape(-1, actor.hidden), h.reshape(-1, actor.hidden)))
    return out.reshape(*lead, actor.hidden)


def qat_forward(actor: Actor, node, edge, mask, h, copies: HeldCopies | None = None,
                weights: dict[str, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Actor.forward (batched form, same arguments) with every grid weight fake-quantized.

    `weights`: fake_quant_weights(actor), computed once per gradient step or rollout; None: now."""
    w = fake_quant_weights(actor) if weights is None else weights
    n = node.shape[1]
    m0 = _dense(actor, w, "gat1.w", F.elu(_dense(actor, w, "enc2", F.elu(_dense(actor, w, "enc1", node)))))
    if copies is None:
        nbr0, edge1, mask1 = m0[:, None, :, :].expand(-1, n, -1, -1), edge, mask
    else:
        nbr0, edge1, mask1 = copies.received(0, m0), with_age(edge, copies.age1, copies.mask1), copies.mask1
    m1 = _dense(actor, w, "gat2.w", _receive(w, "gat1", m0, nbr0, edge, mask))
    nbr1 = m1[:, None, :, :].expand(-1, n, -1, -1) if copies is None else copies.received(1, m1)
    h = _gru(actor, w, _receive(w, "gat2", m1, nbr1, edge1, mask1), h)
    return _dense(actor, w, "head", h), h


# ---- 2. snapping onto the grid ----------------------------------------------------------------
def _on_grid(grid: dict, name: str) -> np.ndarray:
    q, scale = grid[name]
    return dequantize_rows(q.reshape(len(scale), -1), scale).reshape(q.shape)


def solve_a_edge(u: np.ndarray, u_a: np.ndarray, a_edge: np.ndarray) -> np.ndarray:
    """The a_edge closest to the current one with u^T a_edge = u_a (float64 least squares).

    u (H, EDGE_DIM) has full column rank in practice (EDGE_DIM < H), so the solution is exact.  A zero
    column of u (the msg_age column of an upgraded v1 model) leaves its u_a entry at 0 whatever a_edge
    is; its target entry is 0 too there (U^T a_edge of the original), so the system stays consistent.
    Only the change is solved for (minimum norm), keeping a_edge's part that u ignores as it was."""
    delta, *_ = np.linalg.lstsq(u.T, u_a - u.T @ a_edge, rcond=None)
    return a_edge + delta


def snap(actor: Actor) -> Actor:
    """A copy of `actor` whose weights are exactly weight_grid(actor)'s dequantized values.

    Linear weights = q * scale; a_dst, a_src likewise; a_edge solved so that U_snapped^T a_edge is the
    dequantized u_a row.  weight_grid(snap(a)) gives back every q, and every scale exactly but u_a's:
    U^T a_edge of float32 tensors lands within float32 rounding of the grid row (~1e-8 relative)."""
    grid = weight_grid(actor)
    out = copy.deepcopy(actor)
    sd = {k: v.detach().to(torch.float64).numpy() for k, v in actor.state_dict().items()}
    new = {}
    for name, w, _ in LINEAR:
        new[w] = _on_grid(grid, f"{name}_w")
    for prefix, mod in ATTENTION:
        new[f"{mod}.a_dst"] = _on_grid(grid, f"{prefix}_a_dst")
        new[f"{mod}.a_src"] = _on_grid(grid, f"{prefix}_a_src")
        u = new[f"{mod}.u.weight"].astype(np.float32).astype(np.float64)  # as stored
        new[f"{mod}.a_edge"] = solve_a_edge(u, _on_grid(grid, f"{prefix}_u_a"), sd[f"{mod}.a_edge"])
    with torch.no_grad():
        for name, value in new.items():
            out.get_parameter(name).copy_(torch.from_numpy(value))
    return out


# ---- 3. the fine-tuning loop ------------------------------------------------------------------
def distill_loss(pred: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Squared action difference, summed over (u, w), mean over robots."""
    return ((pred - label) ** 2).sum(-1).mean()


def _teacher_links(copies: HeldCopies, hist: MessageHistory) -> HeldCopies:
    """The same radio routing as the student's tick, with the teacher's own past messages."""
    return HeldCopies(copies.age0, copies.age1, copies.mask0, copies.mask1, hist.m0, hist.m1)


@torch.no_grad()
def collect(student: Actor, teacher: Actor, world: World, templates: list[Template], cfg: QATConfig,
            seed: int, noisy: bool = False, spring: str = "weighted",
            record: bool = True) -> tuple[dict, float]:
    """One rollout of the fake-quant student, labelled by the float teacher run alongside; returns the
    time-major record (T, E, N, ...) and the mean squared action gap seen on the way (on-policy).

    With cfg.radio "random" every episode draws its radio from `seed` and `noisy` adds the robustness
    table's sensing noise; `spring`: the spring teacher's variant for the optional bc_loss labels;
    record=False keeps only the gap (the record of a large team is hundreds of MB)."""
    horizon = cfg.horizon or horizon_for(world.n)
    radios = sample_radios(cfg.envs, seed) if cfg.radio == "random" else None
    world.noise = NOISE if radios and noisy else None
    world.reset(mixed_templates(templates, cfg.envs), seed=seed, episodes=cfg.envs, radio=radios)
    h_s, h_t = student.initial_state(cfg.envs, world.n), teacher.initial_state(cfg.envs, world.n)
    hist_s = MessageHistory(cfg.envs, world.n, student.hidden) if radios else None
    hist_t = MessageHistory(cfg.envs, world.n, teacher.hidden) if radios else None
    weights = fake_quant_weights(student)  # fixed for the whole rollout
    rec = defaultdict(list)
    gap = 0.0
    for _ in range(horizon):
        obs = observe(world, history=hist_s)
        links_t = _teacher_links(obs.copies, hist_t) if radios else None
        h_t_in = h_t
        mu_t, h_t = teacher(obs.node, obs.edge, obs.mask, h_t, links_t)
        label = torch.tanh(mu_t)
        if record:
            for k, v in (("node", obs.node), ("edge", obs.edge), ("mask", obs.mask), ("h", h_s),
                         ("h_teacher", h_t_in), ("label", label)):
                rec[k].append(v)
        if record and cfg.alpha_spring > 0:
            rec["spring"].append(teacher_action(world, spring).float())
        mu_s, h_s = qat_forward(student, obs.node, obs.edge, obs.mask, h_s, obs.copies, weights)
        action = torch.tanh(mu_s)
        gap += float(distill_loss(action, label))
        if record and radios:
            for k, v in (("age0", obs.copies.age0.to(torch.int8)), ("age1", obs.copies.age1.to(torch.int8)),
                         ("mask1", obs.copies.mask1), ("m0", obs.copies.sent[0]), ("m1", obs.copies.sent[1])):
                rec[k].append(v)
        if radios:
            hist_s.push(obs.copies, body_velocity(world))
            hist_t.push(links_t, body_velocity(world))
        world.step(action.to(world.dtype))
    return {k: torch.stack(v) for k, v in rec.items()}, gap / horizon


def held_out_gap(student: Actor, teacher: Actor, world: World, templates: list[Template],
                 cfg: QATConfig) -> float:
    """The mean squared action gap on the validation seeds: the same episodes at every call, so the
    numbers of successive iterations compare (the training rollouts' gaps differ by their seeds)."""
    return collect(student, teacher, world, templates, cfg, VALID_SEED_BASE, record=False)[1]


def _chunk_jobs(roll: dict, cfg: QATConfig, gen: torch.Generator) -> list[tuple[int, torch.Tensor]]:
    t_len, e_count = roll["label"].shape[:2]
    jobs = []
    for t0 in range(0, t_len - cfg.chunk + 1, cfg.chunk):
        perm = torch.randperm(e_count, generator=gen)
        jobs += [(t0, perm[b:b + cfg.batch_episodes]) for b in range(0, e_count, cfg.batch_episodes)]
    order = torch.randperm(len(jobs), generator=gen).tolist()
    return [jobs[k] for k in order]


def chunk_loss(student: Actor, roll: dict, t0: int, eps: torch.Tensor, cfg: QATConfig) -> torch.Tensor:
    """The student unrolled over one chunk from its recorded GRU state (radio: on the recorded copies)."""
    weights = fake_quant_weights(student)  # the grid of the current weights, with the STE's gradient
    h = roll["h" if cfg.chunk_start == "student" else "h_teacher"][t0][eps]

    def forward(node, edge, mask, h, copies):
        return qat_forward(student, node, edge, mask, h, copies, weights)

    loss = 0.0
    for t, action in unroll_chunk(forward, roll, t0, eps, cfg.chunk, h):
        loss = loss + distill_loss(action, roll["label"][t][eps])
        if cfg.alpha_spring > 0:
            loss = loss + cfg.alpha_spring * bc_loss(action, roll["spring"][t][eps], cfg.alpha_cos)
    return loss / cfg.chunk


def train_epoch(student: Actor, opt: torch.optim.Optimizer, roll: dict, cfg: QATConfig,
                gen: torch.Generator) -> tuple[float, int]:
    """One pass over every (chunk, episode batch) of a rollout in random order: (mean loss, steps)."""
    jobs = _chunk_jobs(roll, cfg, gen)
    total = 0.0
    for t0, eps in jobs:
        loss = chunk_loss(student, roll, t0, eps, cfg)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(student.parameters(), cfg.clip_grad)
        opt.step()
        total += float(loss.detach())
    return total / max(1, len(jobs)), len(jobs)


def kept_meta(meta: dict, actor: Actor) -> dict:
    """The original file's metadata without the fields save_model writes itself (format, hash)."""
    return {k: v for k, v in meta.items() if k not in (*expected_fields(actor), "hash")}


def _templates(meta: dict, n: int) -> list[Template]:
    """The shapes the model was trained on (meta["shapes"]), for its team size."""
    out: list[Template] = []
    for name in meta["shapes"]:
        out += resolve(name, n)
    return out


@dataclass
class RunState:
    """What a resumed run needs besides the optimizer: progress and the best student so far."""

    iteration: int = -1  # the last finished iteration (-1: none)
    steps: int = 0  # gradient steps so far
    wall: float = 0.0  # training seconds, summed over resumed runs
    gap: float | None = None  # the latest held-out gap
    best_gap: float = float("inf")  # lowest held-out gap so far (the untrained start included)
    best_iteration: int = -1
    best_steps: int = 0
    best: dict | None = None  # the student's state_dict at best_iteration


def lr_at(it: int, cfg: QATConfig) -> float:
    return cfg.lr * (1 - (1 - cfg.lr_final_frac) * it / max(1, cfg.iterations - 1))


def keep_if_best(state: RunState, student: Actor, gap: float, log: RunLog) -> None:
    state.gap = gap
    if gap < state.best_gap:
        state.best_gap, state.best_iteration, state.best_steps = gap, state.iteration, state.steps
        state.best = {k: v.detach().clone() for k, v in student.state_dict().items()}
        log.text(f"qat: best so far (held-out gap {gap:.6f})")


def run_qat(out: Path, cfg: QATConfig, resume: bool = False, command: str | None = None) -> Path:
    """Fine-tune cfg.model on the grid; returns the path of the snapped model file (out/model.pt)."""
    out = Path(out)
    log = RunLog(out)
    teacher, meta = load_model(cfg.model)
    teacher.requires_grad_(False)
    if cfg.radio is None:  # fine-tune on the radio the model was trained with
        cfg = replace(cfg, radio=meta.get("radio") or "off")
    n = int(meta["n_train"])
    templates = _templates(meta, n)
    spring = meta.get("teacher", "placement")
    student = copy.deepcopy(teacher).requires_grad_(True).train()
    opt = torch.optim.Adam(student.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    state = RunState()
    last = out / "qat_last.pt"
    world = World(n)
    if resume and last.exists():
        st = torch.load(last, map_location="cpu", weights_only=False)
        student.load_state_dict(st["student"])
        opt.load_state_dict(st["opt"])
        gen.set_state(st["gen"])
        state = RunState(**st["state"])
        log.text(f"qat: resumed after iteration {state.iteration} ({state.steps} steps)")
    else:
        log.text(f"qat: start from {cfg.model} (hash {meta['hash'][:16]}) N={n} config={asdict(cfg)}")
        if cfg.held_out:
            gap = held_out_gap(student, teacher, world, templates, cfg)
            log.text(f"qat: before training: held-out action gap {gap:.6f} (the untrained snapped model)")
            log.record(stage="qat", iteration=-1, held_out_gap=gap, steps=0, time=0.0)
            keep_if_best(state, student, gap, log)
    wall0 = state.wall
    for it in range(state.iteration + 1, cfg.iterations):
        for group in opt.param_groups:
            group["lr"] = lr_at(it, cfg)
        # rollout k uses seed TRAIN_SEED_BASE + k and, every other one, sensing noise (as dagger.collect)
        seed = TRAIN_SEED_BASE + it
        roll, gap = collect(student, teacher, world, templates, cfg, seed, it % 2 == 1, spring)
        losses = [train_epoch(student, opt, roll, cfg, gen) for _ in range(cfg.epochs)]
        state.iteration, state.steps = it, state.steps + sum(k for _, k in losses)
        rec = {"stage": "qat", "iteration": it, "gap": gap, "loss": sum(x for x, _ in losses) / len(losses),
               "steps": state.steps}
        msg = (f"qat iteration {it}: rollout action gap {gap:.6f} (mean sq, student vs teacher) "
               f"train loss {rec['loss']:.6f} steps {state.steps}")
        if cfg.held_out:
            rec["held_out_gap"] = held_out_gap(student, teacher, world, templates, cfg)
            msg += f" held-out gap {rec['held_out_gap']:.6f}"
        state.wall = wall0 + log.elapsed()
        log.text(f"{msg} wall {state.wall:.0f} s")
        log.record(**rec, time=state.wall)
        if cfg.held_out:
            keep_if_best(state, student, rec["held_out_gap"], log)
        atomic_save({"student": student.state_dict(), "opt": opt.state_dict(), "gen": gen.get_state(),
                     "state": asdict(state), "config": asdict(cfg)}, last)
    kept = {"iteration": state.iteration, "steps": state.steps, "held_out_gap": state.gap}
    if state.best is not None and cfg.keep_best:
        student.load_state_dict(state.best)
        kept = {"iteration": state.best_iteration, "steps": state.best_steps, "held_out_gap": state.best_gap}
        log.text(f"qat: keeping iteration {state.best_iteration} (held-out gap {state.best_gap:.6f})")
    return save_snapped(out / "model.pt", student, meta, cfg, {**kept, "train_wall_s": state.wall}, templates,
                        log, command)


def save_snapped(path: Path, student: Actor, meta: dict, cfg: QATConfig, kept: dict,
                 templates: list[Template], log: RunLog, command: str | None) -> Path:
    """snap(student) as a model file: the original metadata, plus `quant_aware` (and fresh `valid`)."""
    model = snap(student)
    model.eval()
    info = {"grid": GRID, "from": meta["hash"], "from_file": cfg.model, **kept, "config": asdict(cfg),
            "command": command}
    extra = {}
    if cfg.eval_episodes > 0:
        metrics, table = validate(model, templates, int(meta["n_train"]), cfg.eval_episodes,
                                  robust=cfg.radio == "random")
        log.text(f"qat: snapped model on validation\n{table}")
        info["valid_from"] = meta.get("valid")
        extra["valid"] = metrics
    save_model(path, model, **{**kept_meta(meta, model), **extra, "quant_aware": info})
    load_model(path)  # the written file reads back as a model
    log.text(f"qat: wrote {path} (hash {weights_hash(model)[:16]}, iteration {kept['iteration']}, "
             f"{kept['steps']} steps)")
    return path


# ---- command line (the options: export/options.py) -----------------------------------------------
def cmd_quant_aware(args: argparse.Namespace) -> int:
    """`swarmform quant-aware`: the run recorded with the command line as typed."""
    torch.set_num_threads(args.threads)
    cfg = QATConfig(**{f.name: getattr(args, f.name) for f in fields(QATConfig)})
    print(run_qat(Path(args.out), cfg, resume=args.resume, command=args.command_line))
    return 0


def main(argv: list[str] | None = None, prog: str = "python -m swarmform.export.quant_aware") -> int:
    """This module as a program: `swarmform quant-aware`'s options and handler under its own name."""
    parser = argparse.ArgumentParser(prog=prog)
    add_quant_aware_arguments(parser)
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.command_line = " ".join([prog, *argv])
    return cmd_quant_aware(args)


if __name__ == "__main__":
    sys.exit(main())
