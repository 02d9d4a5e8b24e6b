"""Stage 2: MAPPO refinement with a frozen-BC anchor (thesis section 3.5), top to bottom.

Each iteration
  1. rolls out E episodes with the stochastic actor: x ~ Normal(mu, exp(log_std)), a = tanh(x);
     the frozen BC actor runs beside it on the same observations (its tanh(mu) is the anchor target),
     the centralized critic values every robot, the reward is eqs. 3.13-3.17;
  2. computes per-robot GAE advantages (the rollout is truncated at the horizon: bootstrap from V);
  3. for `epochs` passes over chunks of `chunk` steps (unrolled from the recorded GRU state):
       L_actor = L_PPO-clip + lambda_BC || tanh(mu) - tanh(mu_BC) ||^2        (3.18, 3.19)
       L_critic = (V - return)^2
     The ratio is taken on the pre-tanh sample x, where the tanh Jacobian cancels;
  4. every `eval_every` iterations scores the deterministic actor and keeps the best checkpoint.
ppo_last.pt (resume point, atomic) and ppo_best.pt live in the run folder beside bc_best.pt.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch.distributions import Normal

from swarmform.hil_sim.progress import progress
from swarmform.hil_sim.templates import Template
from swarmform.hil_sim.world import World
from swarmform.spec.world import horizon_for

from .actor import Actor
from .checkpoint import atomic_save, load_model
from .common import TRAIN_SEED_BASE, RunLog, log_and_keep_best, mixed_templates, selection_score
from .critic import Critic, critic_inputs
from .observe import observe
from .reward import reward

PPO_SEED_OFFSET = 100_000  # PPO rollouts draw other episodes than BC's


@dataclass
class PPOConfig:
    envs: int = 64
    horizon: int | None = None
    iterations: int = 20
    chunk: int = 20
    batch_episodes: int = 16
    epochs: int = 3
    gamma: float = 0.99
    lam: float = 0.95
    clip: float = 0.2
    lr_actor: float = 1e-4
    lr_critic: float = 1e-3
    lambda_bc: float = 2.0
    ent_coef: float = 0.0
    critic_warmup: int = 1  # first iterations train the critic only (the actor is already good)
    init_log_std: float = -1.5
    eval_every: int = 2
    eval_episodes: int = 16
    seed: int = 0


@torch.no_grad()
def rollout(actor: Actor, bc: Actor, critic: Critic, world: World, templates: list[Template],
            cfg: PPOConfig, it: int) -> dict[str, torch.Tensor]:
    horizon = cfg.horizon or horizon_for(world.n)
    world.reset(mixed_templates(templates, cfg.envs), seed=TRAIN_SEED_BASE + PPO_SEED_OFFSET + it,
                episodes=cfg.envs)
    h = actor.initial_state(cfg.envs, world.n)
    hb = bc.initial_state(cfg.envs, world.n)
    std = actor.log_std.exp()
    keys = ("node", "edge", "mask", "h", "x", "logp", "value", "reward", "cin", "a_bc")
    rec = {k: [] for k in keys}
    for _ in range(horizon):
        obs = observe(world)
        cin = critic_inputs(world, obs.node)
        mu, h_next = actor(obs.node, obs.edge, obs.mask, h)
        mu_bc, hb = bc(obs.node, obs.edge, obs.mask, hb)
        x = mu + std * torch.randn_like(mu)
        a = torch.tanh(x)
        for k, v in (("node", obs.node), ("edge", obs.edge), ("mask", obs.mask), ("h", h), ("x", x),
                     ("logp", Normal(mu, std).log_prob(x).sum(-1)), ("value", critic(cin)),
                     ("cin", cin), ("a_bc", torch.tanh(mu_bc))):
            rec[k].append(v)
        world.step(a)
        rec["reward"].append(reward(world, a).float())
        h = h_next
    out = {k: torch.stack(v) for k, v in rec.items()}
    last_value = critic(critic_inputs(world, observe(world).node))
    out["adv"], out["ret"] = gae(out["reward"], out["value"], last_value, cfg.gamma, cfg.lam)
    return out


def gae(rew, val, last, gamma, lam):
    adv = torch.zeros_like(rew)
    run = torch.zeros_like(last)
    for t in reversed(range(rew.shape[0])):
        nxt = last if t + 1 == rew.shape[0] else val[t + 1]
        delta = rew[t] + gamma * nxt - val[t]
        run = delta + gamma * lam * run
        adv[t] = run
    return adv, adv + val


def update(actor, critic, opt_a, opt_c, roll, cfg: PPOConfig, gen, train_actor: bool) -> dict:
    t_len, e_count = roll["reward"].shape[:2]
    adv = (roll["adv"] - roll["adv"].mean()) / (roll["adv"].std() + 1e-8)
    stats = {"pg": 0.0, "anchor": 0.0, "vloss": 0.0, "clipfrac": 0.0}
    steps = 0
    for _ in range(cfg.epochs):
        jobs = [(t0, perm[b:b + cfg.batch_episodes])
                for t0 in range(0, t_len - cfg.chunk + 1, cfg.chunk)
                for perm in [torch.randperm(e_count, generator=gen)]
                for b in range(0, e_count, cfg.batch_episodes)]
        for k in torch.randperm(len(jobs), generator=gen).tolist():
            t0, eps = jobs[k]
            sl = slice(t0, t0 + cfg.chunk)
            v = critic(roll["cin"][sl][:, eps])
            vloss = ((v - roll["ret"][sl][:, eps]) ** 2).mean()
            opt_c.zero_grad()
            vloss.backward()
            torch.nn.utils.clip_grad_norm_(critic.parameters(), 1.0)
            opt_c.step()
            stats["vloss"] += float(vloss.detach())
            steps += 1
            if not train_actor:
                continue
            h = roll["h"][t0][eps]
            std = actor.log_std.exp()
            pg = anchor = clipfrac = 0.0
            for t in range(t0, t0 + cfg.chunk):
                mu, h = actor(roll["node"][t][eps], roll["edge"][t][eps], roll["mask"][t][eps], h)
                logp = Normal(mu, std).log_prob(roll["x"][t][eps]).sum(-1)
                ratio = torch.exp(logp - roll["logp"][t][eps])
                a_t = adv[t][eps]
                pg = pg - torch.min(ratio * a_t, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * a_t).mean()
                anchor = anchor + ((torch.tanh(mu) - roll["a_bc"][t][eps]) ** 2).sum(-1).mean()
                clipfrac = clipfrac + float(((ratio - 1).abs() > cfg.clip).float().mean())
            pg, anchor = pg / cfg.chunk, anchor / cfg.chunk
            entropy = actor.log_std.sum()  # Gaussian entropy up to a constant, per robot
            loss = pg + cfg.lambda_bc * anchor - cfg.ent_coef * entropy
            opt_a.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(actor.parameters(), 0.5)
            opt_a.step()
            stats["pg"] += float(pg.detach())
            stats["anchor"] += float(anchor.detach())
            stats["clipfrac"] += clipfrac / cfg.chunk
    return {k: v / max(1, steps) for k, v in stats.items()}


def run_ppo(out: Path, n: int, templates: list[Template], bc_path: Path, cfg: PPOConfig,
            resume: bool = False, meta: dict | None = None) -> Path:
    out = Path(out)
    log = RunLog(out)
    torch.manual_seed(cfg.seed)
    bc, bc_meta = load_model(bc_path)
    for p in bc.parameters():
        p.requires_grad_(False)
    actor = copy.deepcopy(bc)
    for p in actor.parameters():
        p.requires_grad_(True)
    actor.train()
    with torch.no_grad():
        actor.log_std.fill_(cfg.init_log_std)
    critic = Critic()
    opt_a = torch.optim.Adam(actor.parameters(), lr=cfg.lr_actor)
    opt_c = torch.optim.Adam(critic.parameters(), lr=cfg.lr_critic)
    gen = torch.Generator().manual_seed(cfg.seed)
    start, best = 0, selection_score(bc_meta["valid"])  # PPO must beat the BC it starts from
    wall0 = float(bc_meta.get("train_wall_s", 0.0))  # the shipped model's wall time includes BC
    last = out / "ppo_last.pt"
    if resume and last.exists():
        st = torch.load(last, map_location="cpu", weights_only=False)
        actor.load_state_dict(st["actor"])
        critic.load_state_dict(st["critic"])
        opt_a.load_state_dict(st["opt_a"])
        opt_c.load_state_dict(st["opt_c"])
        gen.set_state(st["gen"])
        torch.set_rng_state(st["torch_rng"])
        start, best, wall0 = st["iteration"] + 1, st["best"], st.get("wall", wall0)
        log.text(f"ppo: resumed after iteration {st['iteration']} (best {best:.4f})")
    else:
        log.text(f"ppo: start from {bc_path} (valid score {best:.4f}) config={asdict(cfg)}")
    world = World(n)
    meta = {**bc_meta, **(meta or {}), "bc_hash": bc_meta["hash"]}
    for k in ("hash", "stage", "iteration", "valid", "format", "format_version", "train_wall_s"):
        meta.pop(k, None)
    for it in progress(range(start, cfg.iterations), desc="train ppo", unit="iteration", initial=start,
                       total=cfg.iterations):
        roll = rollout(actor, bc, critic, world, templates, cfg, it)
        stats = update(actor, critic, opt_a, opt_c, roll, cfg, gen, train_actor=it >= cfg.critic_warmup)
        ret = float(roll["reward"].sum(0).mean())
        wall = wall0 + log.elapsed()
        rec = {"stage": "ppo", "iteration": it, "return": ret, **stats, "time": wall,
               "log_std": actor.log_std.detach().tolist()}
        msg = (f"ppo iteration {it}: return {ret:.2f} pg {stats['pg']:.4f} anchor {stats['anchor']:.4f} "
               f"vloss {stats['vloss']:.4f} clipfrac {stats['clipfrac']:.3f}")
        best = log_and_keep_best("ppo", actor, it, cfg.iterations, cfg.eval_every, cfg.eval_episodes,
                                 templates, n, best, msg, rec, log, wall, meta)
        atomic_save({"actor": actor.state_dict(), "critic": critic.state_dict(),
                     "opt_a": opt_a.state_dict(), "opt_c": opt_c.state_dict(), "gen": gen.get_state(),
                     "torch_rng": torch.get_rng_state(), "iteration": it, "best": best, "wall": wall,
                     "config": asdict(cfg)}, last)
    return out / "ppo_best.pt"
