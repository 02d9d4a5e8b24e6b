"""Episode starts (positions, headings, latents) and slots rho_i = rank of z_i[0]."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmform.hil_sim.start import is_connected, sample_batch, sample_episode, slots_from_latents
from swarmform.spec.world import DEFAULT, WorldConfig


def _pairwise(p: np.ndarray) -> np.ndarray:
    return np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1))


@pytest.mark.parametrize("n", [3, 10, 28, 100])
def test_start_sampler_invariants(n):
    side = DEFAULT.start_side(n)
    assert side == pytest.approx(1.6 * 0.045 * math.sqrt(n))
    for e in range(3 if n == 100 else 6):
        s = sample_episode(n, seed=5, episode=e)
        assert s.pos.shape == (n, 2)
        assert s.heading.shape == (n,)
        assert s.z.shape == (n, DEFAULT.latent_dim)
        dist = _pairwise(s.pos) + np.eye(n) * 1e9
        assert dist.min() >= DEFAULT.start_min_gap
        assert np.abs(s.pos).max() <= side / 2
        assert is_connected(s.pos, DEFAULT.r_comm)
        assert np.all(s.heading > -math.pi) and np.all(s.heading <= math.pi)
        assert sorted(s.slot.tolist()) == list(range(n))


def test_start_redraws_disconnected_teams():
    """With a short radio most draws are disconnected; every returned start is still connected."""
    cfg = WorldConfig(r_comm=0.07)
    side = cfg.start_side(10)
    for e in range(5):
        s = sample_episode(10, seed=0, episode=e, cfg=cfg)
        assert is_connected(s.pos, cfg.r_comm)
        assert np.abs(s.pos).max() <= side / 2
    # the control: plain placements with this radio are mostly disconnected
    rng = np.random.default_rng(0)
    draws = [rng.uniform(-side / 2, side / 2, (10, 2)) for _ in range(50)]
    assert sum(is_connected(p, cfg.r_comm) for p in draws) < 25


def test_start_is_spread_over_the_square():
    """Uniform in the square, not packed into a corner: positions and headings cover their range."""
    n = 28
    side = DEFAULT.start_side(n)
    pos = np.concatenate([sample_episode(n, 0, e).pos for e in range(10)])
    heading = np.concatenate([sample_episode(n, 0, e).heading for e in range(10)])
    assert pos.min(0).max() < -0.4 * side and pos.max(0).min() > 0.4 * side
    assert abs(pos.mean()) < 0.05 * side
    assert heading.min() < -2.8 and heading.max() > 2.8
    assert abs(heading.mean()) < 0.3
    z = np.concatenate([sample_episode(n, 0, e).z for e in range(10)])
    assert abs(z.mean()) < 0.1 and 0.9 < z.std() < 1.1


def test_is_connected():
    r = DEFAULT.r_comm
    assert is_connected(np.array([[0.0, 0.0], [0.9 * r, 0.0], [1.8 * r, 0.0]]))
    assert not is_connected(np.array([[0.0, 0.0], [0.9 * r, 0.0], [1.9 * r + 0.01, 0.0]]))
    assert not is_connected(np.array([[0.0, 0.0], [r, 0.0], [0.0, 0.1]]))  # r itself is outside


def test_episodes_are_reproducible_and_independent_of_the_batch():
    a = sample_episode(10, seed=7, episode=3)
    b = sample_episode(10, seed=7, episode=3)
    for f in ("pos", "heading", "z", "slot"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    batch = sample_batch(10, seed=7, episodes=5)
    assert batch.pos.shape == (5, 10, 2)
    np.testing.assert_array_equal(batch.pos[3], a.pos)
    np.testing.assert_array_equal(batch.z[3], a.z)
    shifted = sample_batch(10, seed=7, episodes=2, first_episode=3)
    np.testing.assert_array_equal(shifted.heading[0], a.heading)
    np.testing.assert_array_equal(shifted.slot[0], a.slot)
    assert not np.allclose(sample_episode(10, 8, 3).pos, a.pos)
    assert not np.allclose(sample_episode(10, 7, 4).pos, a.pos)


# ---- slots --------------------------------------------------------------------------------------
def test_slots_are_ranks_of_the_first_latent():
    z = np.array([[0.3, 9.0], [-1.2, 0.0], [2.5, -3.0], [0.0, 1.0]])
    np.testing.assert_array_equal(slots_from_latents(z), [2, 0, 3, 1])
    # batched over a leading axis
    zz = np.stack([z, -z])
    np.testing.assert_array_equal(slots_from_latents(zz), [[2, 0, 3, 1], [1, 3, 0, 2]])


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_slots_are_a_permutation_and_equivariant(n, seed):
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((n, 4))
    slot = slots_from_latents(z)
    assert sorted(slot.tolist()) == list(range(n))
    # rho_i is the rank: robot with the k-th smallest z[0] gets slot k
    np.testing.assert_array_equal(np.argsort(z[:, 0])[slot], np.arange(n))
    # relabelling robots permutes slots the same way
    perm = rng.permutation(n)
    np.testing.assert_array_equal(slots_from_latents(z[perm]), slot[perm])
    # only z[0] matters
    z2 = z.copy()
    z2[:, 1:] = rng.standard_normal((n, 3))
    np.testing.assert_array_equal(slots_from_latents(z2), slot)


def test_sampled_slots_match_latents():
    s = sample_batch(12, seed=1, episodes=4)
    np.testing.assert_array_equal(s.slot, slots_from_latents(s.z))
    assert not np.array_equal(s.slot[0], s.slot[1])
