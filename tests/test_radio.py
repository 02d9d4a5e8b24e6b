"""The radio model (hil_sim.radio) and the delay-tolerant actor over it (trainer.held_copies, and the
per-board form, tests/board_reference.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from board_reference import RadioTeam

from swarmform.hil_sim.radio import NEVER, BatchedRadio, Radio, RadioConfig, draws, phase_delay
from swarmform.hil_sim.templates import builtin
from swarmform.hil_sim.world import World
from swarmform.spec.features import A_MAX
from swarmform.trainer.actor import Actor
from swarmform.trainer.policy import ActorPolicy

R = 0.18


def _line(n: int, gap: float) -> np.ndarray:
    """(1, N, 2): robots on a line `gap` apart (everyone in range of everyone for small gaps)."""
    return np.stack([np.arange(n) * gap, np.zeros(n)], -1)[None]


def test_latency_gives_that_age_once_the_first_copy_is_in():
    radio = BatchedRadio([RadioConfig(latency=2)], 4, seed=0, episode0=0, r_comm=R)
    pos = _line(4, 0.05)
    for t in range(6):
        newest = radio.step(t, pos)
        want = t - 2 if t >= 2 else NEVER
        assert (newest[0][:, ~np.eye(4, dtype=bool)] == want).all(), t


def test_clean_radio_delivers_in_range_only_and_now():
    radio = BatchedRadio([RadioConfig()], 3, seed=0, episode0=0, r_comm=R)
    pos = np.array([[[0.0, 0.0], [0.1, 0.0], [0.5, 0.0]]])
    newest = radio.step(0, pos)[0, 0]
    assert newest[0, 1] == 0 and newest[1, 0] == 0
    assert newest[0, 2] == NEVER and newest[2, 1] == NEVER and newest[0, 0] == NEVER


def test_total_loss_delivers_nothing_and_counts_it():
    radio = BatchedRadio([RadioConfig(loss=1.0)], 3, seed=0, episode0=0, r_comm=R)
    for t in range(3):
        newest = radio.step(t, _line(3, 0.05))
    assert (newest == NEVER).all()
    assert radio.counts["lost"] == 3 * 2 * 6 and radio.counts["delivered"] == 0


def test_out_of_order_copy_never_replaces_a_newer_one():
    """Jitter delivers some messages after newer ones: the newest sender tick held never goes back."""
    radio = BatchedRadio([RadioConfig(jitter=3)], 5, seed=3, episode0=0, r_comm=R)
    last = None
    for t in range(40):
        newest = radio.step(t, _line(5, 0.03)).copy()
        if last is not None:
            assert (newest >= last).all()
        assert (newest <= t).all()
        last = newest
    age = 40 - 1 - last[0][:, ~np.eye(5, dtype=bool)]
    assert age.max() <= 3 and age.min() >= 0


def test_ticks_go_one_at_a_time():
    radio = BatchedRadio([RadioConfig()], 3, seed=0, episode0=0, r_comm=R)
    radio.step(0, _line(3, 0.05))
    with pytest.raises(ValueError, match="one at a time"):
        radio.step(2, _line(3, 0.05))


def per_broadcast(cfg, n: int, seed: int, e: int, pos: np.ndarray):
    """Episode e routed one broadcast at a time (the runtime's Radio, a board's keep-the-newest rule
    written out): its radio, the newest copies after each tick, and the copies that came late."""
    radio = Radio(cfg, n, seed, e, R)
    newest = np.full((2, n, n), NEVER)
    pending: dict[int, list] = {}
    out, late = [], 0
    for t in range(len(pos)):
        radio.begin(t, pos[t, e])
        for layer, i, j, sent in pending.pop(t, []):
            newest[layer, i, j] = max(newest[layer, i, j], sent)
        for layer in (0, 1):
            for j in range(n):
                for i, delay in radio.route(j, layer):
                    if delay == 0:
                        newest[layer, i, j] = max(newest[layer, i, j], t)
                    else:
                        pending.setdefault(t + delay, []).append((layer, i, j, t))
                        late += 1
        out.append(newest.copy())
    return radio, out, late


def forms_agree(cfg, n: int, seed: int, pos: np.ndarray):
    """Both forms on positions pos (ticks, E, N, 2): every tick's newest copies equal, episode by
    episode; returns the batched radio and each episode's per-broadcast one."""
    ticks, episodes = pos.shape[:2]
    batched = BatchedRadio([cfg] * episodes, n, seed, 0, R)
    want = [batched.step(t, pos[t]).copy() for t in range(ticks)]
    radios, late = [], 0
    for e in range(episodes):
        radio, got, k = per_broadcast(cfg, n, seed, e, pos)
        radios.append(radio)
        late += k
        for t in range(ticks):
            assert np.array_equal(want[t][e], got[t]), (e, t)
    assert late > 0 and batched.counts["late"] == late
    return batched, radios


def test_batched_and_per_broadcast_radio_agree():
    """The same (seed, episode, tick) draws, routed one broadcast at a time (the runtime's Radio)
    and a tick at a time (BatchedRadio)."""
    cfg = RadioConfig(loss=0.3, latency=1, jitter=2, phase=True)
    forms_agree(cfg, 6, 11, np.random.default_rng(0).uniform(0, 0.2, (30, 3, 6, 2)))


def test_phase_delay_is_per_link_and_drifts():
    cfg = RadioConfig(phase=True, drift=0.02, window=0.25)
    d0 = phase_delay(cfg, 8, 1, 0, 0)
    assert d0.shape == (8, 8) and set(np.unique(d0)) <= {0, 1} and not d0.diagonal().any()
    # a pair cannot both be a tick late to each other: one of them ticks first
    assert not (d0 & d0.T).any()
    later = [phase_delay(cfg, 8, 1, 0, t) for t in range(0, 400, 10)]
    assert any(not np.array_equal(d0, d) for d in later)  # 2 % drift moves phases over 40 s
    assert not phase_delay(RadioConfig(), 8, 1, 0, 5).any()


def test_draws_without_phase_are_the_old_radio_draws():
    """Loss and jitter draw in the order the runtime's radio always did (seeded runs replay)."""
    cfg = RadioConfig(loss=0.25, latency=1, jitter=2)
    lost, delay = draws(cfg, 5, 7, 2, 9)
    rng = np.random.default_rng([7, 2, 9 + (1 << 20)])
    assert np.array_equal(lost, rng.random((3, 5, 5)) < 0.25)
    assert np.array_equal(delay, 1 + rng.integers(0, 3, (3, 5, 5)))


def _actor_that_reads_age(seed: int = 0) -> Actor:
    torch.manual_seed(seed)
    actor = Actor()
    with torch.no_grad():  # a real weight on msg_age (the shipped upgrade path starts at zero)
        actor.gat1.u.weight[:, -1].normal_(0, 1.0)
        actor.gat2.u.weight[:, -1].normal_(0, 1.0)
    return actor.eval()


@pytest.mark.parametrize("cfg", [RadioConfig(loss=0.3, latency=1, jitter=1, phase=True),
                                 RadioConfig(latency=3), RadioConfig(jitter=2, loss=0.5)])
def test_per_board_step_equals_batched_form_with_delays_and_losses(cfg):
    """Every robot as its own board (cache, per-broadcast radio) vs the batched actor over the
    batched radio: the same actions within 1e-5 at every tick, on the same world."""
    n, seed, episodes, ticks = 10, 4, 2, 40
    actor = _actor_that_reads_age()
    world = World(n, radio=cfg)
    world.reset(builtin("hexagonal", n), seed=seed, episodes=episodes)
    policy = ActorPolicy(actor)
    policy.reset(world)
    teams = [RadioTeam(actor, world, e, cfg, seed, e) for e in range(episodes)]
    worst, stale = 0.0, 0
    for _ in range(ticks):
        with torch.no_grad():
            per_board = torch.stack([torch.tanh(team.tick()) for team in teams])
            batched = policy.act(world).float()
        worst = max(worst, float((per_board - batched).abs().max()))
        stale += int(((world.message_ages()[0] > 0) & (world.message_ages()[0] <= A_MAX)).sum())
        world.step(batched)
    assert worst < 1e-5
    assert stale > 100  # the test saw late copies in use, not only fresh ones


def test_clean_radio_is_the_fresh_form_exactly():
    actor = _actor_that_reads_age(1)
    worlds = [World(10), World(10, radio=RadioConfig())]
    policies = [ActorPolicy(actor), ActorPolicy(actor)]
    for w, p in zip(worlds, policies, strict=True):
        w.reset(builtin("circular", 10), seed=2, episodes=3)
        p.reset(w)
    for _ in range(20):
        with torch.no_grad():
            a, b = (p.act(w) for w, p in zip(worlds, policies, strict=True))
        assert torch.equal(a, b)
        for w, act in zip(worlds, (a, b), strict=True):
            w.step(act)


def test_world_without_radio_has_no_message_ages():
    w = World(5)
    w.reset(builtin("circular", 5), seed=0, episodes=1)
    with pytest.raises(ValueError, match="no radio"):
        w.message_ages()


def test_bad_radio_config_is_named():
    with pytest.raises(ValueError, match="loss"):
        RadioConfig(loss=1.5)
    with pytest.raises(ValueError, match="latency"):
        RadioConfig(latency=-1)
    with pytest.raises(ValueError, match="window"):
        RadioConfig(phase=True, window=0.0)


def test_robust_bc_records_the_copies_and_trains_through_stale_messages(tmp_path):
    """radio="random": the rollout records ages and sent messages; a chunk's loss reaches the
    msg_age weights, and the chunks train on the recorded copies."""
    from swarmform.trainer.dagger import BCConfig, collect, train_epoch
    from swarmform.trainer.radio_mix import sample_radios

    cfg = BCConfig(envs=4, horizon=24, chunk=12, batch_episodes=4, radio="random")
    radios = sample_radios(4, 1_000_000)
    assert any(not r.ideal for r in radios)
    actor = _actor_that_reads_age(2).train()
    world = World(10)
    roll = collect(actor, world, [builtin("hexagonal", 10)], cfg, 0, beta=0.5)
    assert roll["age0"].shape == (24, 4, 10, 10) and roll["m0"].shape == (24, 4, 10, 32)
    used = roll["mask"] & (roll["age0"] > 0)
    assert used.any()  # stale copies were in use
    opt = torch.optim.SGD(actor.parameters(), lr=0.0)
    before = {k: v.clone() for k, v in actor.state_dict().items()}
    loss = train_epoch(actor, opt, [roll], cfg, torch.Generator().manual_seed(0))
    assert np.isfinite(loss) and loss > 0
    assert all(torch.equal(before[k], v) for k, v in actor.state_dict().items())  # lr 0: nothing moved
    assert actor.gat1.u.weight.grad[:, -1].abs().sum() > 0  # msg_age reaches the loss


def test_robustness_command_prints_every_case_and_writes_json(tmp_path, capsys):
    import json

    from swarmform.cli import main
    from swarmform.hil_sim.robustness import CASES

    out = tmp_path / "r.json"
    from pathlib import Path

    model = Path(__file__).resolve().parents[1] / "models" / "n10.pt"
    assert main(["robustness", "--model", str(model), "--shape", "circular", "--seeds", "1",
                 "--episodes", "2", "--horizon", "15", "--refuse-late", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    for case in CASES:
        assert case.name in text
    doc = json.loads(out.read_text())
    assert set(doc["rows"]) == {c.name for c in CASES}
    assert set(doc["rows"]["latency 1"]) == {"n10", "n10-refuse"}
