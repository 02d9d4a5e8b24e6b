"""Training: the reward, the BC loss, GAE, and smoke runs of BC, PPO and the train/eval/plot commands.

The smoke runs use tiny configurations (N = 4, two shapes, a few episodes of 20-40 steps); their
checkpoint validation runs as shipped, at the benchmark horizon.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

import swarmform.trainer.mappo as mappo
from swarmform.cli import main
from swarmform.hil_sim.start import EpisodeStart
from swarmform.hil_sim.templates import builtin, resolve
from swarmform.hil_sim.world import World
from swarmform.trainer.checkpoint import load_model
from swarmform.trainer.dagger import BCConfig, bc_loss, run_bc
from swarmform.trainer.mappo import PPOConfig, gae, run_ppo
from swarmform.trainer.reward import reward, stress

N = 4
D = 0.045


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _templates():
    return resolve("triangular", N) + resolve("circular", N)


# ---- reward ------------------------------------------------------------------------------------
def _world_at(pos: np.ndarray, shape: str = "triangular", seed: int = 0) -> World:
    n = len(pos)
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((n, 4))
    slot = np.argsort(np.argsort(z[:, 0]))
    w = World(n)
    w.load(EpisodeStart(pos[None], rng.uniform(-math.pi, math.pi, n)[None], z[None], slot[None]),
           builtin(shape, n))
    return w


def _in_template(shape: str = "triangular", n: int = N, seed: int = 0) -> World:
    w = _world_at(np.zeros((n, 2)), shape, seed)  # to learn the slots
    slot = w.slot[0].numpy()
    return _world_at(builtin(shape, n).points[slot] + [0.3, -0.2], shape, seed)


def test_team_in_the_template_has_zero_stress_and_reward():
    world = _in_template()
    zero = torch.zeros(1, N, 2, dtype=world.dtype)
    world.step(zero)
    assert bool(world.sense().mask[0].sum(-1).min() >= 1)  # connected, no one isolated
    assert int(world.robot_onsets().sum()) == 0
    np.testing.assert_allclose(stress(world).numpy(), 0.0, atol=1e-20)
    np.testing.assert_allclose(reward(world, zero).numpy(), 0.0, atol=1e-20)


def test_isolated_robot_gets_the_connectivity_penalty():
    world = _in_template()
    slot = world.slot[0].numpy()
    pos = world.pos[0].numpy().copy()
    lone = int(np.nonzero(slot == N - 1)[0][0])  # the last triangle point: the rest stay a triangle
    pos[lone] = [2.0, 2.0]
    world = _world_at(pos)
    zero = torch.zeros(1, N, 2, dtype=world.dtype)
    world.step(zero)
    r = reward(world, zero)[0].numpy()
    want = np.zeros(N)
    want[lone] = -0.5
    np.testing.assert_allclose(r, want, atol=1e-12)


def test_action_penalties():
    world = _in_template()
    zero = torch.zeros(1, N, 2, dtype=world.dtype)
    world.step(zero)
    a = torch.tensor([[[0.6, -0.4], [-1.0, 0.0], [0.0, 1.0], [2.0, -3.0]]], dtype=world.dtype)
    diff = (reward(world, a) - reward(world, zero))[0].numpy()
    want = [-0.1 * 0.36 - 0.05 * 0.16, -0.1, -0.05, -0.1 - 0.05]  # the last one clipped to (1, -1)
    np.testing.assert_allclose(diff, want, atol=1e-12)


def test_reward_by_hand_with_a_contact_and_stress():
    # robots 0 and 1 overlap (0.02 m < 0.03 m contact): they touch on the step and are pushed apart
    pos = np.array([[0.0, 0.0], [0.02, 0.0], [0.0, 0.06], [0.07, 0.05]])
    world = _world_at(pos, "rectangular", seed=3)
    a = torch.tensor([[[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.5, 0.0]]], dtype=world.dtype)
    world.step(a)
    p = world.pos[0].numpy()
    dmat = world.d_slot[0].numpy()
    slot = world.slot[0].numpy()
    r_stress = np.zeros(N)
    for i in range(N):
        for j in range(N):
            r = np.linalg.norm(p[j] - p[i])
            if j != i and r < 0.18:
                r_stress[i] -= ((r - dmat[slot[i], slot[j]]) / D) ** 2 / (N - 1)
    contacts = np.array([1, 1, 0, 0])
    want = 1.0 * r_stress.mean() + 0.5 * r_stress - 0.2 * contacts - 0.1 * np.array([0, 0, 0, 0.25])
    assert r_stress.min() < -0.01  # not a trivial case
    np.testing.assert_allclose(reward(world, a)[0].numpy(), want, atol=1e-12)


# ---- BC loss and GAE ---------------------------------------------------------------------------
def test_bc_loss_zero_on_target_positive_elsewhere():
    gen = torch.Generator().manual_seed(0)
    target = torch.rand(3, N, 2, generator=gen) * 2 - 1
    target[0, 0] = 0.0  # a standing label too
    assert float(bc_loss(target.clone(), target, 0.2)) == pytest.approx(0.0, abs=1e-6)
    assert float(bc_loss(target + 0.1, target, 0.2)) > 1e-3
    assert float(bc_loss(-target, target, 0.0)) > 1e-3


def test_bc_loss_by_hand():
    # moving label (0.5, 0): weight 1; a perpendicular prediction -> mse 0.5 and 1 - cos = 1
    t = torch.tensor([[0.5, 0.0]])
    p = torch.tensor([[0.0, 0.5]])
    assert float(bc_loss(p, t, 0.2)) == pytest.approx(0.5 + 0.2 * 1.0, abs=1e-6)
    # slow label (0.05, 0): weight 0.25 + 0.75 * 0.2 = 0.4, no direction term
    t = torch.tensor([[0.05, 0.0]])
    p = torch.tensor([[0.0, 0.0]])
    assert float(bc_loss(p, t, 0.2)) == pytest.approx(0.4 * 0.0025, abs=1e-8)


def test_gae_by_hand():
    gamma, lam = 0.9, 0.8
    rew = torch.tensor([1.0, 2.0, 3.0]).reshape(3, 1, 1)
    val = torch.tensor([0.5, 1.0, 1.5]).reshape(3, 1, 1)
    last = torch.tensor([2.0]).reshape(1, 1)
    adv, ret = gae(rew, val, last, gamma, lam)
    d2 = 3 + 0.9 * 2.0 - 1.5  # 3.3
    d1 = 2 + 0.9 * 1.5 - 1.0  # 2.35
    d0 = 1 + 0.9 * 1.0 - 0.5  # 1.4
    a2 = d2
    a1 = d1 + 0.72 * a2  # 4.726
    a0 = d0 + 0.72 * a1  # 4.80272
    np.testing.assert_allclose(adv.flatten().numpy(), [a0, a1, a2], atol=1e-5)
    np.testing.assert_allclose(ret.flatten().numpy(), [a0 + 0.5, a1 + 1.0, a2 + 1.5], atol=1e-5)
    # robots are independent: a second robot with its own numbers
    rew2 = torch.stack([rew[:, :, 0], torch.zeros(3, 1)], -1)
    val2 = torch.stack([val[:, :, 0], torch.ones(3, 1)], -1)
    adv2, _ = gae(rew2, val2, torch.tensor([[2.0, 1.0]]), gamma, lam)
    np.testing.assert_allclose(adv2[..., 0].flatten().numpy(), [a0, a1, a2], atol=1e-5)
    # robot 2: delta = 0 + 0.9 * 1 - 1 = -0.1 every step
    np.testing.assert_allclose(adv2[..., 1].flatten().numpy(),
                               [-0.1 * (1 + 0.72 + 0.72**2), -0.1 * 1.72, -0.1], atol=1e-6)


# ---- smoke runs --------------------------------------------------------------------------------
def _history(path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def bc_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bc")
    cfg = BCConfig(envs=4, horizon=40, iterations=2, eval_every=1, eval_episodes=2, batch_episodes=2,
                   chunk=10)
    best = run_bc(out, N, _templates(), cfg)
    files = sorted(p.name for p in out.iterdir())
    first = _history(out / "history.jsonl")
    cfg.iterations = 3
    run_bc(out, N, _templates(), cfg, resume=True)
    return out, best, files, first


@pytest.mark.slow
def test_bc_writes_its_run_folder(bc_run):
    out, best, files, first = bc_run
    assert best == out / "bc_best.pt"
    assert files == ["bc_best.pt", "bc_last.pt", "history.jsonl", "train.log"]
    assert [r["iteration"] for r in first] == [0, 1]
    for r in first:
        assert r["stage"] == "bc" and math.isfinite(r["loss"]) and "succ@0.25d" in r
    actor, meta = load_model(best)
    assert meta["stage"] == "bc" and meta["n_train"] == N
    assert meta["shapes"] == ["triangular", "circular"]
    assert "bc iteration 1" in (out / "train.log").read_text()


@pytest.mark.slow
def test_bc_resume_continues(bc_run):
    out, _, _, _ = bc_run
    hist = [r for r in _history(out / "history.jsonl") if r["stage"] == "bc"]
    assert [r["iteration"] for r in hist] == [0, 1, 2]
    assert [r["beta"] for r in hist] == pytest.approx([1.0, 0.9, 0.8])
    times = [r["time"] for r in hist]
    assert times == sorted(times)  # wall time adds up over the resumed run
    st = torch.load(out / "bc_last.pt", map_location="cpu", weights_only=False)
    assert st["iteration"] == 2
    assert "resumed after iteration 1" in (out / "train.log").read_text()


@pytest.mark.slow
def test_ppo_smoke_actor_moves_only_after_critic_warmup(bc_run, tmp_path, monkeypatch):
    out_bc, best, _, _ = bc_run
    bc, _ = load_model(best)
    seen = []
    real_update = mappo.update

    def spy(actor, critic, opt_a, opt_c, roll, cfg, gen, train_actor):
        before = {k: v.clone() for k, v in actor.state_dict().items()}
        c_before = {k: v.clone() for k, v in critic.state_dict().items()}
        stats = real_update(actor, critic, opt_a, opt_c, roll, cfg, gen, train_actor)
        moved = max(float((actor.state_dict()[k] - v).abs().max()) for k, v in before.items())
        c_moved = max(float((critic.state_dict()[k] - v).abs().max()) for k, v in c_before.items())
        seen.append((train_actor, moved, c_moved))
        return stats

    monkeypatch.setattr(mappo, "update", spy)
    cfg = PPOConfig(envs=4, horizon=40, iterations=2, eval_every=1, eval_episodes=2, batch_episodes=2,
                    chunk=10, critic_warmup=1)
    run_ppo(tmp_path, N, _templates(), best, cfg)
    assert (tmp_path / "ppo_last.pt").exists()
    assert [s[0] for s in seen] == [False, True]
    assert seen[0][1] == 0.0 and seen[0][2] > 0  # warmup: the critic learns, the actor does not
    assert seen[1][1] > 0
    st = torch.load(tmp_path / "ppo_last.pt", map_location="cpu", weights_only=False)
    assert st["iteration"] == 1
    changed = [k for k, v in bc.state_dict().items() if not torch.equal(st["actor"][k], v)]
    assert changed and "log_std" in changed
    assert any(k != "log_std" for k in changed)
    hist = [r for r in _history(tmp_path / "history.jsonl") if r["stage"] == "ppo"]
    assert [r["iteration"] for r in hist] == [0, 1]
    assert hist[0]["pg"] == 0.0 and hist[1]["pg"] != 0.0
    assert all(math.isfinite(r["return"]) and r["return"] < 0 for r in hist)
    assert not (out_bc / "ppo_last.pt").exists()


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli")
    rc = main(["train", "--n", "4", "--shapes", "triangular,circular", "--out", str(out), "--stage", "all",
               "--bc-iterations", "1", "--ppo-iterations", "1", "--envs", "2", "--horizon", "20",
               "--eval-episodes", "1"])
    return rc, out


@pytest.mark.slow
def test_cli_train_writes_the_model(cli_run):
    rc, out = cli_run
    assert rc == 0
    assert (out / "model.pt").exists() and (out / "bc_best.pt").exists()
    assert (out / "ppo_last.pt").exists()
    actor, meta = load_model(out / "model.pt")
    assert meta["n_train"] == 4 and meta["stage"] in ("bc", "ppo")
    stages = {r["stage"] for r in _history(out / "history.jsonl")}
    assert stages == {"bc", "ppo"}


@pytest.mark.slow
def test_cli_eval_writes_json(cli_run, tmp_path, capsys):
    _, out = cli_run
    dest = tmp_path / "eval.json"
    rc = main(["eval", "--model", str(out / "model.pt"), "--shape", "triangular", "--seeds", "1",
               "--episodes", "2", "--horizon", "20", "--json", str(dest)])
    assert rc == 0
    doc = json.loads(dest.read_text())
    assert doc["n"] == 4  # the model's team size
    assert [r["shape"] for r in doc["rows"]] == ["triangular"]
    row = doc["rows"][0]
    assert row["succ@0.4d"] in (0.0, 0.5, 1.0) and row["match_d"] > 0
    printed = capsys.readouterr().out
    assert "model" in printed and "teacher" in printed


@pytest.mark.slow
def test_cli_plot(cli_run, capsys):
    _, out = cli_run
    assert main(["plot", str(out)]) == 0
    png = (out / "curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000


def test_cli_eval_missing_model(capsys):
    assert main(["eval", "--model", "/nonexistent.pt"]) == 2
    err = capsys.readouterr().err
    assert "/nonexistent.pt" in err and "error" in err


def test_cli_plot_missing_history(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    assert "history.jsonl" in capsys.readouterr().err


def test_a_rollout_switches_shapes_halfway_and_executes_filtered_actions(monkeypatch):
    """BCConfig(random_shapes, switch, safety): the last half of the episodes on random achiral
    shapes, every episode told another shape to hold from half the horizon, and what the world executes is the
    safety layer's filtered action (the labels stay the teacher's)."""
    from swarmform.hil_sim.world import World
    from swarmform.trainer import dagger
    from swarmform.trainer.actor import Actor

    cfg = BCConfig(envs=4, horizon=10, random_shapes=0.5, switch=True, safety=True)
    world = World(N)
    switched, filtered = [], []
    real_switch, real_apply = World.command_shape, dagger.safety.apply

    def spy_switch(self, templates, at, entry=0):
        switched.append((self.t, at, [t.name for t in templates]))
        return real_switch(self, templates, at, entry)

    def spy_apply(w, action):
        filtered.append(action.shape)
        return real_apply(w, action)

    monkeypatch.setattr(World, "command_shape", spy_switch)
    monkeypatch.setattr(dagger.safety, "apply", spy_apply)
    roll = dagger.collect(Actor(), world, _templates(), cfg, it=0, beta=1.0)
    assert roll["target"].shape[:2] == (10, 4) and len(filtered) == 10
    ((t, at, names),) = switched
    assert (t, at) == (0, 5) and names[:2] == ["circular", "triangular"]  # the templates, shifted by one
    assert all(name.startswith("random-") for name in names[2:])
    start = dagger.episode_shapes(_templates(), N, 4, 0.5, dagger.TRAIN_SEED_BASE)
    assert [s.name for s in start[:2]] == ["triangular", "circular"] and start[2].name != names[2]
