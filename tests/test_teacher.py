"""The spring teacher (thesis eqs. 3.4-3.8): batched vs per-robot, signs, zero force, equivariance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmform.hil_sim.physics import unicycle
from swarmform.hil_sim.sensing import sense
from swarmform.hil_sim.start import slots_from_latents
from swarmform.hil_sim.templates import builtin
from swarmform.spec.world import DEFAULT
from swarmform.trainer.teacher import (
    F_NORM_FACTOR,
    SpringTeacher,
    force_to_action,
    spring_action,
    spring_action_one,
)

D = DEFAULT.d


def _sensing(pos: np.ndarray, heading: np.ndarray):
    return sense(torch.as_tensor(pos, dtype=torch.float64), torch.as_tensor(heading, dtype=torch.float64))


def _random_case(seed: int, e: int = 3, n: int = 9, box: float = 0.25):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-box / 2, box / 2, (e, n, 2))
    heading = rng.uniform(-math.pi, math.pi, (e, n))
    want = rng.uniform(0.02, 0.15, (e, n, n))
    want = (want + want.transpose(0, 2, 1)) / 2
    return pos, heading, want


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.05, 0.25, 0.6]))
def test_batched_equals_per_robot(seed, box):
    pos, heading, want = _random_case(seed, box=box)
    s = _sensing(pos, heading)
    batched = spring_action(s, torch.as_tensor(want)).numpy()
    for e in range(pos.shape[0]):
        for i in range(pos.shape[1]):
            nbrs = [(float(s.rel_pos[e, i, j, 0]), float(s.rel_pos[e, i, j, 1]), want[e, i, j])
                    for j in torch.nonzero(s.mask[e, i]).flatten().tolist()]
            np.testing.assert_allclose(batched[e, i], spring_action_one(nbrs), atol=1e-9, rtol=0)
    # actions lie in the box the teacher promises: u in [0, 1], w in [-1, 1]
    assert batched[..., 0].min() >= 0.0 and batched[..., 0].max() <= 1.0
    assert np.abs(batched[..., 1]).max() <= 1.0


def _one_neighbour(x: float, y: float, want: float):
    """Robot 0 at the origin facing +x, its one neighbour at body (x, y), both via the batched path."""
    pos = np.array([[[0.0, 0.0], [x, y], [5.0, 5.0]]])
    heading = np.zeros((1, 3))
    d_pair = torch.full((1, 3, 3), want, dtype=torch.float64)
    return spring_action(_sensing(pos, heading), d_pair)[0, 0].numpy()


def _step_distance(x: float, y: float, want: float) -> tuple[float, float]:
    """Distance to the neighbour before and after one step of robot 0 under the teacher."""
    a = _one_neighbour(x, y, want)
    new, _ = unicycle(torch.zeros(1, 2, dtype=torch.float64), torch.zeros(1, dtype=torch.float64),
                      torch.as_tensor(a[None], dtype=torch.float64))
    return math.hypot(x, y), math.hypot(x - float(new[0, 0]), y - float(new[0, 1]))


def test_farther_than_desired_moves_toward():
    u, w = _one_neighbour(0.1, 0.0, D)
    assert u == pytest.approx(1.0) and w == pytest.approx(0.0)
    before, after = _step_distance(0.1, 0.0, D)
    assert after == pytest.approx(before - DEFAULT.step_len)
    # off to the left and ahead: turns left, still closes in
    u, w = _one_neighbour(0.08, 0.03, D)
    assert u > 0 and w == pytest.approx(math.atan2(0.03, 0.08) / DEFAULT.dtheta_max)
    before, after = _step_distance(0.08, 0.03, D)
    assert after < before


def test_closer_than_desired_moves_away():
    # neighbour behind, too close: the force points forward, away from it
    u, w = _one_neighbour(-0.035, 0.0, D)
    assert u == pytest.approx(1.0) and w == pytest.approx(0.0)  # 0.010 m error saturates F_norm
    before, after = _step_distance(-0.035, 0.0, D)
    assert after > before
    # neighbour ahead, too close: no forward drive, turn around (w saturates)
    u, w = _one_neighbour(0.035, 0.0, D)
    assert u == 0.0 and abs(w) == pytest.approx(1.0)
    # a small error gives a proportional, unsaturated drive
    u, w = _one_neighbour(-(D - 0.001), 0.0, D)
    assert u == pytest.approx(0.001 / (F_NORM_FACTOR * D)) and u < 1.0


def test_zero_force_gives_zero_action():
    # exactly at the desired distance
    np.testing.assert_array_equal(_one_neighbour(D, 0.0, D), [0.0, 0.0])
    assert spring_action_one([(D, 0.0, D)]) == (0.0, 0.0)
    # two equal, opposite pulls cancel
    pos = np.array([[[0.0, 0.0], [0.1, 0.0], [-0.1, 0.0], [5.0, 5.0]]])
    d_pair = torch.full((1, 4, 4), D, dtype=torch.float64)
    np.testing.assert_array_equal(spring_action(_sensing(pos, np.zeros((1, 4))), d_pair)[0, 0].numpy(),
                                  [0.0, 0.0])
    assert spring_action_one([(0.1, 0.0, D), (-0.1, 0.0, D)]) == (0.0, 0.0)
    # no neighbour at all
    np.testing.assert_array_equal(spring_action(_sensing(pos, np.zeros((1, 4))), d_pair)[0, 3].numpy(),
                                  [0.0, 0.0])
    assert spring_action_one([]) == (0.0, 0.0)


def test_force_to_action():
    f = torch.tensor([[1e-2, 0.0], [0.0, 1e-3], [-1e-3, 1e-9], [0.5 * F_NORM_FACTOR * D, 0.0]],
                     dtype=torch.float64)
    a = force_to_action(f).numpy()
    np.testing.assert_allclose(a[0], [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(a[1], [0.0, 1.0], atol=1e-12)  # cos(90 deg) = 0: turn in place
    np.testing.assert_allclose(a[2], [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(a[3], [0.5, 0.0], atol=1e-12)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_teacher_is_permutation_equivariant(seed):
    rng = np.random.default_rng(seed)
    n = 10
    tpl = builtin("triangular", n)
    pos = rng.uniform(-0.1, 0.1, (1, n, 2))
    heading = rng.uniform(-math.pi, math.pi, (1, n))
    z = rng.standard_normal((1, n, 4))
    perm = rng.permutation(n)

    def act(p, h, zz):
        slot = slots_from_latents(zz[0])
        dd = torch.as_tensor(tpl.distances[np.ix_(slot, slot)][None])
        return spring_action(_sensing(p, h), dd).numpy()[0]

    base = act(pos, heading, z)
    permuted = act(pos[:, perm], heading[:, perm], z[:, perm])
    np.testing.assert_allclose(permuted, base[perm], atol=1e-12, rtol=0)


def test_spring_teacher_policy_reads_the_world():
    from swarmform.hil_sim.world import World

    world = World(6)
    world.reset(builtin("hexagonal", 6), seed=1, episodes=2)
    teacher = SpringTeacher()
    teacher.reset(world)
    a = teacher.act(world)
    assert a.shape == (2, 6, 2)
    torch.testing.assert_close(a, spring_action(world.sense(), world.d_pair, world.cfg), rtol=0, atol=0)
    assert float(a.abs().sum()) > 0
