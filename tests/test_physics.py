"""Physics of BENCHMARK.md: unicycle limits, wrap, contacts, the push-apart pass, reproducibility."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmform.hil_sim.physics import pair_index, push_apart, unicycle, wrap
from swarmform.hil_sim.reference import ReferenceWorld
from swarmform.hil_sim.start import EpisodeStart
from swarmform.hil_sim.templates import builtin
from swarmform.hil_sim.world import World
from swarmform.spec.world import DEFAULT
from swarmform.trainer.teacher import spring_action

DC = DEFAULT.contact_dist
STEP = DEFAULT.v_max * DEFAULT.dt


def _t(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, dtype=np.float64))


def sequential_push(pos) -> np.ndarray:
    """BENCHMARK.md's push-apart, straight from the text: one pass over i < j in index order."""
    p = [[float(x), float(y)] for x, y in pos]
    n = len(p)
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy = p[j][0] - p[i][0], p[j][1] - p[i][1]
            dist = math.sqrt(dx * dx + dy * dy)
            if dist < DC:
                ux, uy = (dx / dist, dy / dist) if dist > 0 else (1.0, 0.0)
                half = (DC - dist) / 2
                p[i][0] -= half * ux
                p[i][1] -= half * uy
                p[j][0] += half * ux
                p[j][1] += half * uy
    return np.array(p)


# ---- wrap ---------------------------------------------------------------------------------------
def test_wrap_boundaries():
    x = _t([-math.pi, math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 0.0, 1.0, -1.0, 7.0, -7.0])
    want = [math.pi, math.pi, math.pi, math.pi, 0.0, 0.0, 1.0, -1.0, 7.0 - 2 * math.pi,
            -7.0 + 2 * math.pi]
    np.testing.assert_allclose(wrap(x).numpy(), want, atol=1e-12)
    assert float(wrap(_t([-math.pi]))[0]) == math.pi


def test_wrap_range_and_equivalence():
    x = torch.linspace(-40.0, 40.0, 100_001, dtype=torch.float64)
    y = wrap(x)
    assert bool(((y > -math.pi) & (y <= math.pi)).all())
    k = (x - y) / (2 * math.pi)
    np.testing.assert_allclose(k.numpy(), np.round(k.numpy()), atol=1e-9)


def test_wrap_one_ulp_above_minus_pi():
    x = float(np.nextafter(-math.pi, 0.0))
    y = float(wrap(_t([x]))[0])
    assert -math.pi < y <= math.pi


# ---- unicycle -----------------------------------------------------------------------------------
def test_speed_and_turn_limits_hold_for_out_of_range_actions():
    g = torch.Generator().manual_seed(0)
    e, n = 4, 16
    pos = torch.rand(e, n, 2, generator=g, dtype=torch.float64)
    heading = wrap(torch.rand(e, n, generator=g, dtype=torch.float64) * 7)
    action = (torch.rand(e, n, 2, generator=g, dtype=torch.float64) - 0.5) * 12  # in [-6, 6]
    action[0] = 5.0
    action[1] = -5.0
    new_pos, new_heading = unicycle(pos, heading, action)
    disp = torch.sqrt(((new_pos - pos) ** 2).sum(-1))
    turn = wrap(new_heading - heading).abs()
    assert float(disp.max()) <= STEP + 1e-15
    assert float(turn.max()) <= math.pi / 6 + 1e-12
    # saturated actions use exactly the limits
    np.testing.assert_allclose(disp[:2].numpy(), STEP, rtol=1e-12)
    np.testing.assert_allclose(turn[:2].numpy(), math.pi / 6, rtol=1e-12)
    assert bool(((new_heading > -math.pi) & (new_heading <= math.pi)).all())


def test_heading_first_then_move():
    pos = torch.zeros(1, 1, 2, dtype=torch.float64)
    heading = torch.zeros(1, 1, dtype=torch.float64)
    new_pos, new_heading = unicycle(pos, heading, _t([[[1.0, 1.0]]]))
    assert float(new_heading[0, 0]) == pytest.approx(math.pi / 6)
    np.testing.assert_allclose(new_pos[0, 0].numpy(),
                               [STEP * math.cos(math.pi / 6), STEP * math.sin(math.pi / 6)], atol=1e-15)
    # half actions: half the turn and half the step; reversing moves backwards
    new_pos, new_heading = unicycle(pos, heading, _t([[[-0.5, -0.5]]]))
    assert float(new_heading[0, 0]) == pytest.approx(-math.pi / 12)
    np.testing.assert_allclose(new_pos[0, 0].numpy(), [-0.5 * STEP * math.cos(math.pi / 12),
                                                       0.5 * STEP * math.sin(math.pi / 12)], atol=1e-15)


def test_world_step_displacement_before_push_is_bounded():
    """In a world with contacts, the pre-push displacement (what the robot drove) is bounded."""
    world = World(12)
    world.reset(builtin("circular", 12), seed=4, episodes=3)
    g = torch.Generator().manual_seed(1)
    for _ in range(20):
        a = (torch.rand(3, 12, 2, generator=g, dtype=torch.float64) - 0.5) * 10
        moved, h = unicycle(world.pos, world.heading, a)
        assert float(torch.sqrt(((moved - world.pos) ** 2).sum(-1)).max()) <= STEP + 1e-15
        assert float(wrap(h - world.heading).abs().max()) <= math.pi / 6 + 1e-12
        world.step(a)
        np.testing.assert_array_equal(world.heading.numpy(), h.numpy())
        assert float(world.last_action.abs().max()) <= 1.0


def test_headings_stay_wrapped_after_many_turns():
    world = World(5)
    world.reset(builtin("triangular", 5), seed=0, episodes=2)
    for k in range(300):
        w = 5.0 if k % 50 < 37 else -3.0
        a = torch.stack([torch.full((2, 5), 0.2, dtype=torch.float64),
                         torch.full((2, 5), w, dtype=torch.float64)], -1)
        world.step(a)
        assert bool(((world.heading > -math.pi) & (world.heading <= math.pi)).all())
    # it really turned: 300 steps of 30 degrees (222 left, 78 right) from the start headings
    start = World(5)
    start.reset(builtin("triangular", 5), seed=0, episodes=2)
    net = (222 - 78) * math.pi / 6
    np.testing.assert_allclose(wrap(world.heading - start.heading - net).numpy(), 0.0, atol=1e-9)


def test_world_rejects_bad_actions():
    world = World(4)
    world.reset(builtin("rectangular", 4), seed=0, episodes=1)
    with pytest.raises(ValueError, match="action shape"):
        world.step(torch.zeros(1, 3, 2))
    a = torch.zeros(1, 4, 2)
    a[0, 2, 1] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite action at \[episode, robot, component\] = \[0, 2, 1\]"):
        world.step(a)


# ---- push-apart ---------------------------------------------------------------------------------
def test_isolated_pair_resolved_to_contact_distance():
    a, b = np.array([0.31, -0.2]), np.array([0.31, -0.2]) + 0.02 * np.array([0.6, 0.8])
    far = np.array([[1.0, 1.0], [-1.0, 1.0]])
    pos = _t(np.vstack([a, far[0], b, far[1]])[None])
    out = push_apart(pos).numpy()[0]
    assert np.linalg.norm(out[2] - out[0]) == pytest.approx(DC, abs=1e-12)
    np.testing.assert_allclose((out[0] + out[2]) / 2, (a + b) / 2, atol=1e-15)
    # pushed along the line between centres
    np.testing.assert_allclose((out[2] - out[0]) / DC, [0.6, 0.8], atol=1e-12)
    np.testing.assert_array_equal(out[[1, 3]], far)


def test_coincident_pair_pushed_along_x():
    pos = _t([[[0.1, 0.2], [0.1, 0.2], [0.5, 0.5]]])
    out = push_apart(pos).numpy()[0]
    np.testing.assert_allclose(out[:2], [[0.1 - DC / 2, 0.2], [0.1 + DC / 2, 0.2]], atol=1e-15)


def test_chain_keeps_a_residual_overlap():
    # 0 - 1 pushed first, then 1 - 2 pushes 1 back into 0: one pass leaves 0 - 1 overlapping
    out = push_apart(_t([[[0.0, 0.0], [0.02, 0.0], [0.04, 0.0]]])).numpy()[0]
    np.testing.assert_allclose(out[:, 0], [-0.005, 0.0175, 0.0475], atol=1e-15)
    np.testing.assert_allclose(out[:, 1], 0.0, atol=0)
    assert out[1, 0] - out[0, 0] == pytest.approx(0.0225)  # < 0.030: the residual overlap


def test_no_overlap_is_untouched():
    pos = _t([[[0.0, 0.0], [0.0301, 0.0], [0.0, 0.0301], [0.2, 0.2]]])
    np.testing.assert_array_equal(push_apart(pos).numpy(), pos.numpy())


def test_pair_order_is_i_major():
    pi, pj = pair_index(4)
    assert list(zip(pi.tolist(), pj.tolist(), strict=True)) == [(0, 1), (0, 2), (0, 3), (1, 2),
                                                                 (1, 3), (2, 3)]


@st.composite
def clusters(draw):
    """A batch of dense clusters: boxes, chains and coincident points (same N in every episode)."""
    n = draw(st.integers(2, 14))
    e = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(e):
        kind = draw(st.sampled_from(["box", "chain", "coincident", "mixed"]))
        if kind == "box":
            side = draw(st.sampled_from([0.004, 0.02, 0.05, 0.1]))
            p = rng.uniform(-side / 2, side / 2, (n, 2))
        elif kind == "chain":
            gap = draw(st.floats(0.0, 0.035))
            ang = rng.uniform(0, 2 * math.pi)
            p = np.arange(n)[:, None] * gap * np.array([math.cos(ang), math.sin(ang)])
            p = p[rng.permutation(n)] if draw(st.booleans()) else p
        elif kind == "coincident":
            p = np.repeat(rng.uniform(-0.01, 0.01, (1, 2)), n, axis=0)
        else:
            p = rng.uniform(-0.03, 0.03, (n, 2))
            k = draw(st.integers(1, n))
            p[:k] = p[0]  # k robots on one point
        out.append(p)
    return np.stack(out)


# torch's vectorised float64 sqrt is not correctly rounded on this CPU build (1 ulp off in about
# 1.3% of inputs, measured), and a tight chain of pushes is chaotic: a 1-ulp difference can flip a
# later `dist < 0.030` and move robots by 1e-4 m.  Both passes are then valid IEEE evaluations of the
# same rule, so the examples are fixed (derandomize) rather than drawn anew on every CI run.
@settings(max_examples=60, deadline=None, derandomize=True)
@given(clusters())
def test_batched_push_apart_equals_sequential_pass(batch):
    out = push_apart(_t(batch)).numpy()
    for e in range(len(batch)):
        np.testing.assert_allclose(out[e], sequential_push(batch[e]), atol=1e-10, rtol=0)


@settings(max_examples=15, deadline=None)
@given(clusters(), st.floats(1e-4, 0.05))
def test_push_apart_result_does_not_depend_on_slack(batch, slack):
    np.testing.assert_allclose(push_apart(_t(batch), slack=slack).numpy(), push_apart(_t(batch)).numpy(),
                               atol=1e-12, rtol=0)


def test_push_apart_widens_the_slack_when_pushes_reach_skipped_pairs(monkeypatch):
    """A cluster where pushes reach beyond the first slack: the episode is redone, still exact."""
    import swarmform.hil_sim.physics as physics

    calls = []
    inner = physics._sequential_pass
    monkeypatch.setattr(physics, "_sequential_pass", lambda *a, **k: calls.append(1) or inner(*a, **k))
    rng = np.random.default_rng(0)
    batch = np.stack([rng.uniform(-0.025, 0.025, (12, 2)), rng.uniform(-0.5, 0.5, (12, 2)),
                      np.zeros((12, 2))])
    out = physics.push_apart(_t(batch)).numpy()
    assert len(calls) >= 2, "the dense cluster must need a second pass"
    for e in range(3):
        np.testing.assert_allclose(out[e], sequential_push(batch[e]), atol=1e-10, rtol=0)


def test_push_apart_matches_reference_world_pass():
    rng = np.random.default_rng(5)
    pos = rng.uniform(-0.05, 0.05, (20, 2))
    ref = ReferenceWorld(pos, np.zeros(20))
    ref.step([(0.0, 0.0)] * 20)  # no motion: only the push-apart
    np.testing.assert_allclose(push_apart(_t(pos[None])).numpy()[0], np.array(ref.pos), atol=1e-12)


# ---- episodes -----------------------------------------------------------------------------------
def _rollout(world: World, steps: int) -> list[torch.Tensor]:
    seen = []
    for _ in range(steps):
        onsets = world.step(spring_action(world.sense(), world.d_pair, world.cfg))
        seen += [world.pos.clone(), world.heading.clone(), onsets.clone()]
    return seen


def test_same_seed_reproduces_an_episode_exactly():
    tpl = builtin("hexagonal", 10)
    w1, w2 = World(10), World(10)
    w1.reset(tpl, seed=3, episodes=2)
    w2.reset(tpl, seed=3, episodes=2)
    for a, b in zip(_rollout(w1, 40), _rollout(w2, 40), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(w1.collisions, w2.collisions)


def test_different_seeds_differ():
    tpl = builtin("hexagonal", 10)
    w1, w2 = World(10), World(10)
    w1.reset(tpl, seed=3, episodes=1)
    w2.reset(tpl, seed=4, episodes=1)
    assert float((w1.pos - w2.pos).abs().max()) > 1e-3
    assert not torch.equal(w1.z, w2.z)
    _rollout(w1, 5)
    _rollout(w2, 5)
    assert float((w1.pos - w2.pos).abs().max()) > 1e-3
    # and so do two episodes of one seed
    w1.reset(tpl, seed=3, episodes=2)
    assert float((w1.pos[0] - w1.pos[1]).abs().max()) > 1e-3


@pytest.mark.parametrize("e", [0, 3, 5])
def test_episode_of_a_batch_equals_it_sampled_alone(e):
    tpl = builtin("rectangular", 10)
    batch, alone = World(10), World(10)
    batch.reset(tpl, seed=2, episodes=6)
    alone.reset(tpl, seed=2, episodes=1, first_episode=e)
    for name in ("pos", "heading", "z", "slot", "d_pair"):
        assert torch.equal(getattr(batch, name)[e], getattr(alone, name)[0]), name
    for _ in range(30):
        batch.step(spring_action(batch.sense(), batch.d_pair))
        alone.step(spring_action(alone.sense(), alone.d_pair))
    np.testing.assert_allclose(batch.pos[e].numpy(), alone.pos[0].numpy(), atol=1e-12, rtol=0)
    np.testing.assert_allclose(batch.heading[e].numpy(), alone.heading[0].numpy(), atol=1e-12, rtol=0)
    assert int(batch.collisions[e]) == int(alone.collisions[0])


# ---- contact onsets -----------------------------------------------------------------------------
def _head_on_world(gap: float) -> World:
    """Robots 0 and 1 face each other gap apart on the x axis; robot 2 is far away."""
    world = World(3)
    start = EpisodeStart(pos=np.array([[[0.0, 0.0], [gap, 0.0], [0.0, 1.0]]]),
                         heading=np.array([[0.0, math.pi, 0.0]]), z=np.zeros((1, 3, 4)),
                         slot=np.array([[0, 1, 2]]))
    world.load(start, builtin("triangular", 3))
    return world


def _drive(u0: float, u1: float) -> torch.Tensor:
    return _t([[[u0, 0.0], [u1, 0.0], [0.0, 0.0]]])


def test_contact_onsets_count_first_touch_only():
    world = _head_on_world(0.045)
    gaps, onsets = [], []
    plan = [1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 0.7, 0.7, 0.7]
    for u in plan:
        onsets.append(int(world.step(_drive(u, u))[0]))
        gaps.append(float(world.pos[0, 1, 0] - world.pos[0, 0, 0]))
    # 0.035 (free), 0.025 -> touch, pushed to 0.030; 0.020 -> still touching; again;
    # back off twice to 0.040, 0.050; then approach 0.7 * 5 mm each: 0.043, 0.036, 0.029 -> touch
    assert onsets == [0, 1, 0, 0, 0, 0, 0, 0, 1]
    np.testing.assert_allclose(gaps, [0.035, 0.030, 0.030, 0.030, 0.040, 0.050, 0.043, 0.036, 0.030],
                               atol=1e-12)
    assert int(world.collisions[0]) == 2
    # the touching state is the pre-push one: the robots end each touching step exactly 0.030 apart
    assert bool(world.contact[0, 0])


def test_contact_counts_before_the_push():
    # pushed to exactly 0.030 m, the pair is not "in contact" by the distance after the push;
    # standing still, it is not in contact again, so no onset; one nudge makes a new onset
    world = _head_on_world(0.025)
    assert int(world.step(_drive(0.0, 0.0))[0]) == 1
    assert int(world.step(_drive(0.0, 0.0))[0]) == 0
    assert not bool(world.contact[0, 0])  # 0.030 is not < 0.030
    assert int(world.step(_drive(0.2, 0.0))[0]) == 1
    assert int(world.collisions[0]) == 2
