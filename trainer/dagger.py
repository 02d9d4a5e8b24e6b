"""Stage 1: DAgger behaviour cloning of the spring teacher (thesis section 3.4), top to bottom.

Each iteration
  1. rolls out E episodes (every shape in the batch) executing a = beta a_teacher + (1-beta) a_actor,
     beta annealed from 1 to 0, while the teacher labels every state the team visits;
  2. appends the rollout (observations, labels, the actor's hidden state at every step) to a
     small FIFO of recent rollouts;
  3. trains on chunks of `chunk` steps, each unrolled from the hidden state recorded at its start
     (chunked backpropagation through time), with the weighted MSE + direction-cosine loss (3.12);
  4. every `eval_every` iterations scores the deterministic actor on validation seeds, all shapes,
     and keeps the best checkpoint.
With `radio="random"` every rollout episode draws its own radio (trainer.radio_mix: loss, latency,
jitter, free-running clock phases) and every other rollout senses with noise: the actor acts on the
copies of its neighbours' messages the radio delivered, and the chunks are unrolled on the same
copies (a stale message carries the gradient back to the tick that sent it, inside a chunk).
`init` starts from a model file instead of random weights (fine-tuning).
A run folder holds bc_last.pt (resume point, written atomically every iteration) and bc_best.pt.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch

from swarmform.hil_sim.progress import progress
from swarmform.hil_sim.radio import RadioConfig
from swarmform.hil_sim.switching import lead_for
from swarmform.hil_sim.templates import Template, random_shapes
from swarmform.hil_sim.world import World
from swarmform.spec.features import A_MAX
from swarmform.spec.world import horizon_for

from . import safety
from .actor import Actor
from .checkpoint import atomic_save, load_model
from .common import TRAIN_SEED_BASE, RunLog, log_and_keep_best
from .held_copies import HeldCopies, MessageHistory
from .observe import body_velocity, observe
from .radio_mix import rollout_noise, sample_radios
from .teacher import teacher_action


@dataclass
class BCConfig:
    envs: int = 64  # parallel episodes per rollout
    horizon: int | None = None  # steps per rollout (BENCHMARK's horizon by default)
    iterations: int = 30
    beta_warmup: int = 10  # beta goes 1 -> 0 linearly over these iterations, then stays 0
    chunk: int = 20  # BPTT chunk length
    batch_episodes: int = 16  # episodes per gradient step (all their robots)
    epochs: int = 2  # passes over the FIFO per iteration
    fifo: int = 3  # rollouts kept
    lr: float = 1e-3  # decays linearly to lr_final_frac * lr over the run
    lr_final_frac: float = 0.1
    alpha_cos: float = 0.2
    eval_every: int = 2
    eval_episodes: int = 16
    teacher: str = "placement"
    seed: int = 0
    radio: str = "off"  # off: every message fresh; random: each episode its own radio (radio_mix)
    init: str | None = None  # a model file to start from (fine-tuning) instead of random weights
    random_shapes: float = 0.0  # fraction of each rollout's episodes on fresh random achiral shapes
    switch: bool = False  # every episode switches to another shape halfway (formation switching)
    safety: bool = False  # the boards' safety layer filters every action the world executes
    channel: str = "ideal"  # rollouts and validation on this shared channel (spec/channel.py)


def beta_at(it: int, cfg: BCConfig) -> float:
    return max(0.0, 1.0 - it / cfg.beta_warmup) if cfg.beta_warmup > 0 else 0.0


def episode_shapes(templates: list[Template], n: int, envs: int, random_frac: float, seed: int,
                   shift: int = 0) -> list[Template]:
    """A rollout's shape per episode: the templates in turn (shifted by `shift`), the last
    round(random_frac * envs) of them fresh random achiral shapes of `seed` (hil_sim.templates)."""
    shapes = [templates[(e + shift) % len(templates)] for e in range(envs)]
    k = int(round(random_frac * envs))
    if k:
        shapes[envs - k:] = random_shapes(n, k, seed)
    return shapes


@torch.no_grad()
def collect(actor: Actor, world: World, templates: list[Template], cfg: BCConfig, it: int,
            beta: float) -> dict[str, torch.Tensor]:
    """One rollout of the mixed policy; returns time-major tensors (T, E, N, ...).  With cfg.switch
    every episode is told another shape to hold from halfway through (World.command_shape, into
    robot 0 lead_for(N) ticks ahead: the boards' flood carries it); with cfg.safety the world
    executes the safety layer's filtered actions, while the label stays the teacher's own."""
    horizon = cfg.horizon or horizon_for(world.n)
    seed = TRAIN_SEED_BASE + it
    radios = sample_radios(cfg.envs, seed) if cfg.radio == "random" else None
    if cfg.channel != "ideal":  # every episode's radio on the shared channel
        radios = ([replace(r, channel=cfg.channel) for r in radios] if radios
                  else [RadioConfig(channel=cfg.channel)] * cfg.envs)
    world.noise = rollout_noise(it) if cfg.radio == "random" else None
    world.reset(episode_shapes(templates, world.n, cfg.envs, cfg.random_shapes, seed), seed=seed,
                episodes=cfg.envs, radio=radios)
    h = actor.initial_state(cfg.envs, world.n)
    hist = MessageHistory(cfg.envs, world.n, actor.hidden) if radios else None
    keys = ("node", "edge", "mask", "h", "target") + (("age0", "age1", "mask1", "m0", "m1") if radios else ())
    rec = {k: [] for k in keys}
    for t in range(horizon):
        if cfg.switch and t == max(0, horizon // 2 - lead_for(world.n)):  # held from horizon // 2
            world.command_shape(episode_shapes(templates, world.n, cfg.envs, cfg.random_shapes,
                                               seed + (1 << 20), shift=1), at=horizon // 2)
        obs = observe(world, history=hist)
        target = teacher_action(world, cfg.teacher).float()
        rec["node"].append(obs.node)
        rec["edge"].append(obs.edge)
        rec["mask"].append(obs.mask)
        rec["h"].append(h)
        rec["target"].append(target)
        mu, h = actor(obs.node, obs.edge, obs.mask, h, obs.copies)
        if hist is not None:
            copies = obs.copies
            rec["age0"].append(copies.age0.to(torch.int8))
            rec["age1"].append(copies.age1.to(torch.int8))
            rec["mask1"].append(copies.mask1)
            rec["m0"].append(copies.sent[0])
            rec["m1"].append(copies.sent[1])
            hist.push(copies, body_velocity(world))
        act = beta * target + (1 - beta) * torch.tanh(mu)
        world.step(safety.apply(world, act) if cfg.safety else act)
    return {k: torch.stack(v) for k, v in rec.items()}


def _past(roll: dict, key: str, t0: int, eps: torch.Tensor) -> torch.Tensor:
    """(A_MAX, B, N, H): what the rollout sent 1..A_MAX ticks before t0 (zeros before the start)."""
    m = roll[key]
    rows = [m[t0 - 1 - a][eps] if t0 - 1 - a >= 0 else torch.zeros_like(m[0][eps]) for a in range(A_MAX)]
    return torch.stack(rows)


def unroll_chunk(forward, roll: dict, t0: int, eps: torch.Tensor, steps: int, h: torch.Tensor):
    """Yield (t, tanh(mu)) for `steps` ticks of a recorded rollout from GRU state h.

    forward(node, edge, mask, h, copies) -> (mu, h).  With a radio the actor reads the recorded
    copies of its neighbours' messages (copies); this tick's messages join the history the next tick
    reads, with their graph, so a stale message carries the gradient back to the tick that sent it."""
    radio = "age0" in roll
    if radio:
        past0, past1 = _past(roll, "m0", t0, eps), _past(roll, "m1", t0, eps)
    for t in range(t0, t0 + steps):
        copies = None
        if radio:
            copies = HeldCopies(roll["age0"][t][eps].long(), roll["age1"][t][eps].long(),
                                roll["mask"][t][eps], roll["mask1"][t][eps], past0, past1)
        mu, h = forward(roll["node"][t][eps], roll["edge"][t][eps], roll["mask"][t][eps], h, copies)
        if radio:
            past0 = torch.cat([copies.sent[0].unsqueeze(0), past0[:-1]], 0)
            past1 = torch.cat([copies.sent[1].unsqueeze(0), past1[:-1]], 0)
        yield t, torch.tanh(mu)


def bc_loss(pred: torch.Tensor, target: torch.Tensor, alpha_cos: float) -> torch.Tensor:
    """Eq. 3.12: MSE weighted down for slow labels, plus 1 - cos where the teacher moves clearly."""
    speed = target.norm(dim=-1)
    weight = 0.25 + 0.75 * (speed / 0.25).clamp(max=1.0)
    mse = (weight * ((pred - target) ** 2).sum(-1)).mean()
    moving = (speed > 0.1).float()
    cos = torch.nn.functional.cosine_similarity(pred, target, dim=-1, eps=1e-6)
    cos_loss = ((1 - cos) * moving).sum() / moving.sum().clamp(min=1.0)
    return mse + alpha_cos * cos_loss


def train_epoch(actor: Actor, opt: torch.optim.Optimizer, fifo: list[dict], cfg: BCConfig,
                gen: torch.Generator) -> float:
    """One pass over every (rollout, chunk, episode batch) of the FIFO, in random order."""
    jobs = []
    for r, roll in enumerate(fifo):
        t_len, e_count = roll["target"].shape[:2]
        for t0 in range(0, t_len - cfg.chunk + 1, cfg.chunk):
            perm = torch.randperm(e_count, generator=gen)
            for b in range(0, e_count, cfg.batch_episodes):
                jobs.append((r, t0, perm[b:b + cfg.batch_episodes]))
    order = torch.randperm(len(jobs), generator=gen).tolist()
    total = 0.0
    for k in order:
        r, t0, eps = jobs[k]
        roll = fifo[r]
        loss = 0.0
        for t, action in unroll_chunk(actor, roll, t0, eps, cfg.chunk, roll["h"][t0][eps]):
            loss = loss + bc_loss(action, roll["target"][t][eps], cfg.alpha_cos)
        loss = loss / cfg.chunk
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(actor.parameters(), 1.0)
        opt.step()
        total += float(loss.detach())
    return total / max(1, len(order))


def run_bc(out: Path, n: int, templates: list[Template], cfg: BCConfig, resume: bool = False,
           meta: dict | None = None) -> Path:
    out = Path(out)
    log = RunLog(out)
    torch.manual_seed(cfg.seed)
    actor = Actor()
    lineage = None
    if cfg.init:
        actor, init_meta = load_model(cfg.init)
        actor.train()
        # what the model card says this run started from, even once the init file is replaced
        lineage = {k: init_meta.get(k) for k in ("hash", "command", "train_wall_s", "init_from")}
        qa = init_meta.get("quant_aware")
        if isinstance(qa, dict):
            lineage["quant_aware"] = {k: qa.get(k) for k in ("command", "train_wall_s")}
    opt = torch.optim.Adam(actor.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    start, best, fifo, wall0 = 0, -1e9, [], 0.0
    last = out / "bc_last.pt"
    if resume and last.exists():
        st = torch.load(last, map_location="cpu", weights_only=False)
        actor.load_state_dict(st["actor"])
        opt.load_state_dict(st["opt"])
        gen.set_state(st["gen"])
        start, best, wall0 = st["iteration"] + 1, st["best"], st.get("wall", 0.0)
        log.text(f"bc: resumed after iteration {st['iteration']} (best {best:.4f})")
    else:
        log.text(f"bc: start N={n} shapes={[t.name for t in templates]} config={asdict(cfg)}")
    world = World(n)
    meta = {**(meta or {}), "n_train": n, "shapes": [t.name for t in templates], "teacher": cfg.teacher,
            "radio": cfg.radio, "init": cfg.init, "init_from": lineage, "random_shapes": cfg.random_shapes,
            "switch": cfg.switch, "safety": cfg.safety, "channel": cfg.channel}
    for it in progress(range(start, cfg.iterations), desc="train bc", unit="iteration", initial=start,
                       total=cfg.iterations):
        beta = beta_at(it, cfg)
        for group in opt.param_groups:
            group["lr"] = cfg.lr * (1 - (1 - cfg.lr_final_frac) * it / max(1, cfg.iterations - 1))
        # a resumed run starts with an empty FIFO; the first rollout refills it
        fifo = (fifo + [collect(actor, world, templates, cfg, it, beta)])[-cfg.fifo:]
        loss = sum(train_epoch(actor, opt, fifo, cfg, gen) for _ in range(cfg.epochs)) / cfg.epochs
        wall = wall0 + log.elapsed()  # training seconds, summed over resumed runs
        rec = {"stage": "bc", "iteration": it, "beta": beta, "loss": loss, "time": wall}
        best = log_and_keep_best("bc", actor, it, cfg.iterations, cfg.eval_every, cfg.eval_episodes,
                                 templates, n, best, f"bc iteration {it}: beta {beta:.2f} loss {loss:.4f}",
                                 rec, log, wall, meta, robust=cfg.radio == "random", safety=cfg.safety,
                                 random_shapes=cfg.random_shapes, channel=cfg.channel)
        atomic_save({"actor": actor.state_dict(), "opt": opt.state_dict(), "gen": gen.get_state(),
                     "iteration": it, "best": best, "wall": wall, "config": asdict(cfg)}, last)
    return out / "bc_best.pt"
