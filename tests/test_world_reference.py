"""The batched world (float64) against the plain per-robot reference of hil_sim.reference.

Both start from the same sampled episode and are driven by the teacher: the batched
trainer.teacher.spring_action for the world, and trainer.teacher.spring_action_one per robot (with
ReferenceWorld.neighbours and D[slot_i, slot_j]) for the reference.

The two implementations round differently in the last bit (torch's trig and reductions vs math's),
and the dynamics amplify such differences: the teacher's heading is atan2 of a small, nearly
balanced force, and the push-apart magnifies an offset across the line of centres by 0.030 / dist
for robots held in contact.  Two free-running copies therefore part (beyond 1e-9 m) after some 30-100
steps for reasons that have nothing to do with the rules of the world, even when fed identical
actions.  So the long test re-starts the batched world from the reference's state before every
step (carrying the contact state and the collision count over), lets each be driven by its own
teacher, and asks for the same state one step later; a short test runs the two closed loops
independently, with no re-syncing.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from swarmform.hil_sim.physics import pair_index
from swarmform.hil_sim.reference import ReferenceWorld
from swarmform.hil_sim.reference import wrap as ref_wrap
from swarmform.hil_sim.start import EpisodeStart, sample_batch, sample_episode
from swarmform.hil_sim.templates import BUILTIN, builtin
from swarmform.hil_sim.world import World
from swarmform.trainer.teacher import spring_action, spring_action_one


def _pair(n: int, shape: str, seed: int, episode: int = 0):
    tpl = builtin(shape, n)
    start = sample_episode(n, seed, episode)
    world = World(n)
    world.load(sample_batch(n, seed, 1, first_episode=episode), tpl)
    ref = ReferenceWorld(start.pos, start.heading)
    return tpl, start, world, ref


def _ref_actions(ref: ReferenceWorld, d_template: np.ndarray, slot: np.ndarray):
    return [spring_action_one([(x, y, d_template[slot[i], slot[j]]) for j, x, y, _ in ref.neighbours(i)])
            for i in range(ref.n)]


def _check_sensing(world: World, ref: ReferenceWorld, tol: float = 1e-12) -> None:
    s = world.sense()
    for i in range(ref.n):
        nb = ref.neighbours(i)
        assert torch.nonzero(s.mask[0, i]).flatten().tolist() == [j for j, *_ in nb], i
        for j, x, y, h in nb:
            assert abs(float(s.rel_pos[0, i, j, 0]) - x) < tol
            assert abs(float(s.rel_pos[0, i, j, 1]) - y) < tol
            assert abs(float(s.range[0, i, j]) - math.hypot(x, y)) < tol
            dh = float(s.rel_heading[0, i, j]) - h
            assert abs(ref_wrap(dh)) < tol  # same angle (robust to the +-pi seam)


def _check_state(world: World, ref: ReferenceWorld, tol: float) -> None:
    np.testing.assert_allclose(world.pos[0].numpy(), np.array(ref.pos), atol=tol, rtol=0)
    np.testing.assert_allclose(world.heading[0].numpy(), np.array(ref.heading), atol=tol, rtol=0)
    assert int(world.collisions[0]) == ref.collisions


def _resync(world: World, ref: ReferenceWorld, start, tpl) -> None:
    """Load the reference's state into the world, keeping the world's contact state and count."""
    contact, collisions = world.contact.clone(), world.collisions.clone()
    state = EpisodeStart(np.array([ref.pos]), np.array([ref.heading]), start.z[None], start.slot[None])
    world.load(state, tpl)
    world.contact, world.collisions = contact, collisions


def _contact_set(world: World) -> set[tuple[int, int]]:
    pi, pj = pair_index(world.n)
    return {(int(pi[p]), int(pj[p])) for p in torch.nonzero(world.contact[0]).flatten().tolist()}


@pytest.mark.parametrize(("n", "shape", "seed"), [(10, "hexagonal", 0), (10, "rectangular", 1),
                                                 (28, "triangular", 2), (28, "circular", 3)])
def test_world_equals_reference_step_for_step(n, shape, seed):
    tpl, start, world, ref = _pair(n, shape, seed)
    d_template = tpl.distances
    # the world's desired distances are D[slot_i, slot_j] of the template
    np.testing.assert_array_equal(world.d_pair[0].numpy(), d_template[np.ix_(start.slot, start.slot)])
    onsets_total = 0
    for _ in range(150):
        _resync(world, ref, start, tpl)
        _check_sensing(world, ref)
        batched = spring_action(world.sense(), world.d_pair, world.cfg)
        per_robot = _ref_actions(ref, d_template, start.slot)
        np.testing.assert_allclose(batched[0].numpy(), np.array(per_robot), atol=1e-9, rtol=0)
        onsets = int(world.step(batched)[0])
        assert onsets == ref.step(per_robot)
        onsets_total += onsets
        _check_state(world, ref, 1e-9)
        assert _contact_set(world) == ref.in_contact
    assert onsets_total == int(world.collisions[0]) == ref.collisions
    assert onsets_total > 0, "the episode should exercise contacts and the push-apart"
    # and the teacher really moved the robots (not a frozen, trivially equal pair)
    assert np.abs(np.array(ref.pos) - start.pos).max() > 0.02


@pytest.mark.parametrize("n", [10, 28])
def test_independent_closed_loops_agree_over_a_short_horizon(n):
    tpl, start, world, ref = _pair(n, "hexagonal", seed=5, episode=2)
    for _ in range(20):
        world.step(spring_action(world.sense(), world.d_pair, world.cfg))
        ref.step(_ref_actions(ref, tpl.distances, start.slot))
        _check_state(world, ref, 1e-9)


@pytest.mark.parametrize("shape", BUILTIN)
def test_sensing_equals_reference_neighbours_on_sampled_starts(shape):
    for e in range(3):
        _, _, world, ref = _pair(21, shape, seed=9, episode=e)
        _check_sensing(world, ref)


def test_world_with_one_template_per_episode():
    n = 6
    tpls = [builtin(s, n) for s in BUILTIN]
    start = sample_batch(n, seed=0, episodes=4)
    world = World(n)
    world.load(start, tpls)
    for e, tpl in enumerate(tpls):
        slot = start.slot[e]
        np.testing.assert_array_equal(world.d_pair[e].numpy(), tpl.distances[np.ix_(slot, slot)])
    with pytest.raises(ValueError, match="3 templates for 4 episodes"):
        world.load(start, tpls[:3])
    with pytest.raises(ValueError, match="has 7 points but the team has N=6"):
        world.load(start, builtin("circular", 7))
    with pytest.raises(ValueError, match="N >= 3"):
        World(2)
