"""The world's compiled kernels (hil_sim/native): the plain loops, to the bit, and the torch fallback."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tools import require

from swarmform.hil_sim import native
from swarmform.hil_sim.physics import push_apart, push_apart_fast
from swarmform.hil_sim.reference import ReferenceWorld
from swarmform.hil_sim.sensing import sense, sense_torch
from swarmform.hil_sim.templates import builtin
from swarmform.hil_sim.world import World
from swarmform.spec.world import DEFAULT
from swarmform.trainer.teacher import SpringTeacher

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))


@pytest.fixture(scope="module")
def lib():
    require("cc")
    lib = native.load()
    assert lib is not None, "a C compiler is on PATH but the kernels did not build"
    return lib


def _crowd(seed: int, e: int, n: int) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return torch.as_tensor(rng.uniform(-1, 1, (e, n, 2)) * 0.012 * math.sqrt(n))  # many overlaps


def _plain_pass(p: np.ndarray, dc: float) -> np.ndarray:
    """BENCHMARK.md's push-apart, one pair at a time, in Python floats."""
    p = p.copy()
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            dx, dy = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1]
            d = math.sqrt(dx * dx + dy * dy)
            if d < dc:
                ux, uy = (dx / d, dy / d) if d > 0 else (1.0, 0.0)
                h = (dc - d) / 2
                p[i, 0] -= h * ux
                p[i, 1] -= h * uy
                p[j, 0] += h * ux
                p[j, 1] += h * uy
    return p


@pytest.mark.parametrize("n", [3, 10, 28, 100])
def test_push_apart_kernel_is_the_plain_loop_to_the_bit(lib, n):
    pos = _crowd(n, 6, n)
    fast = push_apart_fast(pos).numpy()
    for e in range(len(pos)):
        np.testing.assert_array_equal(fast[e], _plain_pass(pos[e].numpy(), DEFAULT.contact_dist))
    np.testing.assert_allclose(fast, push_apart(pos).numpy(), rtol=0, atol=1e-15)  # the torch pass


def test_push_apart_kernel_handles_coincident_centres(lib):
    pos = torch.tensor([[[0.0, 0.0], [0.0, 0.0], [0.1, 0.1]]], dtype=torch.float64)
    out = push_apart_fast(pos).numpy()[0]
    np.testing.assert_array_equal(out[:2], [[-0.015, 0.0], [0.015, 0.0]])


@pytest.mark.parametrize("n", [3, 10, 28, 100])
def test_sense_kernel_equals_the_torch_form_and_the_reference(lib, n):
    rng = np.random.default_rng(n)
    pos = torch.as_tensor(rng.uniform(-0.2, 0.2, (5, n, 2)))
    heading = torch.as_tensor(rng.uniform(-math.pi, math.pi, (5, n)))
    heading[0, 0] = math.pi  # the wrap's edges
    heading[0, 1] = -math.pi + 1e-16
    a, b = sense(pos, heading), sense_torch(pos, heading)
    for f in ("mask", "rel_pos", "rel_heading"):
        assert torch.equal(getattr(a, f), getattr(b, f)), f
    np.testing.assert_allclose(a.range.numpy(), b.range.numpy(), rtol=1e-15, atol=0)  # torch fuses mul-add
    ref = ReferenceWorld(pos[1].numpy(), heading[1].numpy())
    for i in range(n):
        nbrs = ref.neighbours(i)
        assert [j for j, *_ in nbrs] == a.mask[1, i].nonzero().flatten().tolist()
        for j, x, y, rh in nbrs:
            assert (a.rel_pos[1, i, j, 0].item(), a.rel_pos[1, i, j, 1].item()) == (x, y)
            assert math.isclose(a.rel_heading[1, i, j].item(), rh, abs_tol=1e-15)


def test_without_kernels_the_world_runs_the_same_episode(lib, monkeypatch):
    """SWARMFORM_KERNELS=torch (or no compiler): the torch forms give the same trajectories (over a
    few steps: the two differ in the last bit where torch fuses a multiply-add, and a crowd of
    contacts amplifies that)."""

    def episode():
        world = World(21)
        world.reset(builtin("rectangular", 21), seed=2, episodes=3)
        teacher = SpringTeacher("weighted")
        for _ in range(15):
            world.step(teacher.act(world))
        return world.positions(), world.collisions.clone()

    fast_pos, fast_coll = episode()
    monkeypatch.setenv("SWARMFORM_KERNELS", "torch")
    monkeypatch.setattr(native, "_LIB", False)
    assert native.load() is None
    slow_pos, slow_coll = episode()
    np.testing.assert_allclose(fast_pos, slow_pos, rtol=0, atol=1e-12)
    assert torch.equal(fast_coll, slow_coll)


def test_the_benchmarks_numpy_world_is_the_same_world():
    """bench/world.py's plain numpy baseline steps the same episodes as the batched world."""
    from world import NumpyWorld  # bench/world.py

    n, e = 10, 4
    world = World(n)
    tpl = builtin("hexagonal", n)
    world.reset(tpl, seed=0, episodes=e)
    ref = NumpyWorld(world.positions(), world.heading.numpy(), world.d_pair.numpy())
    teacher = SpringTeacher()
    for _ in range(40):
        act = teacher.act(world)
        np.testing.assert_allclose(ref.teacher(), act.numpy(), rtol=0, atol=1e-9)
        world.step(act)
        ref.step(act.numpy())
        np.testing.assert_allclose(ref.pos, world.positions(), rtol=0, atol=1e-12)
    assert np.array_equal(ref.collisions, world.collisions.numpy())
