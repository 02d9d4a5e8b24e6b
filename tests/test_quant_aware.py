"""export.quant_aware: fake quantization, snapping onto export.quantize.weight_grid, the QAT loop."""

from __future__ import annotations

import copy
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from swarmform.export import quant_aware as qa
from swarmform.export.quant_aware import QATConfig, fq_rows, qat_forward, run_qat, snap
from swarmform.export.quantize import LINEAR, dequantize_rows, weight_grid
from swarmform.hil_sim.radio import RadioConfig
from swarmform.hil_sim.templates import resolve
from swarmform.hil_sim.world import World
from swarmform.trainer.actor import Actor
from swarmform.trainer.checkpoint import load_model, weights_hash
from swarmform.trainer.held_copies import MessageHistory
from swarmform.trainer.observe import observe

pytestmark = pytest.mark.usefixtures("one_torch_thread")

REPO = Path(__file__).resolve().parent.parent
N10 = REPO / "models" / "n10.pt"
# 4 episodes of 30 steps, 3 chunks of 10 x 2 batches of 2 episodes: 6 gradient steps per iteration
TINY = QATConfig(model=str(N10), envs=4, horizon=30, iterations=2, chunk=10, batch_episodes=2,
                 eval_episodes=0, held_out=False)


def random_actor(seed: int = 0, zero_age_column: bool = True) -> Actor:
    """A fresh actor; with the zero msg_age column of U that an upgraded v1 model has."""
    torch.manual_seed(seed)
    actor = Actor()
    if zero_age_column:
        with torch.no_grad():
            for mod in ("gat1", "gat2"):
                actor.get_parameter(f"{mod}.u.weight")[:, -1] = 0.0
    return actor


def assert_same_grid(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name][0], b[name][0], err_msg=name)
        if name.endswith("_u_a"):  # U^T a_edge of float32 tensors cannot hit a float64 scale exactly
            np.testing.assert_allclose(a[name][1], b[name][1], rtol=1e-6, atol=0, err_msg=name)
        else:
            np.testing.assert_array_equal(a[name][1], b[name][1], err_msg=name)


@pytest.mark.parametrize("make", [lambda: load_model(N10)[0], random_actor], ids=["n10", "random"])
def test_snap_is_on_the_grid(make):
    actor = make()
    grid = weight_grid(actor)
    snapped = snap(actor)
    assert_same_grid(grid, weight_grid(snapped))
    sd = snapped.state_dict()
    for name, w, _ in LINEAR:  # every weight is q * scale up to float32 rounding
        q, s = grid[f"{name}_w"]
        want = dequantize_rows(q, s).reshape(q.shape)
        np.testing.assert_allclose(sd[w].double().numpy(), want, rtol=1e-7, atol=1e-12, err_msg=name)
    for mod in ("gat1", "gat2"):
        u_a = sd[f"{mod}.u.weight"].double().numpy().T @ sd[f"{mod}.a_edge"].double().numpy()
        q, s = grid[f"{mod}_u_a"]
        # float32 a_edge: within a ten-thousandth of a grid step (rounding needs less than half a step)
        np.testing.assert_allclose(u_a, q * s[0], rtol=0, atol=1e-4 * s[0])
    assert_same_grid(weight_grid(snapped), weight_grid(snap(snapped)))  # snapping is idempotent


def test_snap_changes_only_grid_weights():
    actor = load_model(N10)[0]
    snapped = snap(actor)
    for name, t in actor.state_dict().items():
        if "bias" in name or name == "log_std":
            assert torch.equal(t, snapped.state_dict()[name]), name
    assert weights_hash(snapped) != weights_hash(actor)


def test_solve_a_edge_with_a_zero_column():
    rng = np.random.default_rng(0)
    u = rng.normal(size=(32, 20))
    u[:, 5] = 0.0
    target = rng.normal(size=20)
    target[5] = 0.0
    a0 = rng.normal(size=32)
    a = qa.solve_a_edge(u, target, a0)
    np.testing.assert_allclose(u.T @ a, target, atol=1e-12)
    # the least change: a - a0 lies in the column space of u (nothing in what u ignores)
    null = np.linalg.svd(u.T)[2][19:]  # rank 19: the last 13 right singular vectors
    np.testing.assert_allclose(null @ (a - a0), 0, atol=1e-10)


def test_ste_forward_on_grid_backward_identity():
    torch.manual_seed(1)
    w = torch.randn(6, 5, requires_grad=True)
    out = fq_rows(w)
    q, s = weight_grid_rows(w.detach())
    np.testing.assert_allclose(out.detach().double().numpy(), q * s[:, None], rtol=1e-6)
    g = torch.randn(6, 5)
    (out * g).sum().backward()
    assert torch.equal(w.grad, g)


def weight_grid_rows(w: torch.Tensor):
    from swarmform.export.quantize import quantize_rows

    return quantize_rows(w.double().numpy())


def test_qat_forward_is_the_snapped_actor():
    """Fake-quant forward of the float actor == plain forward of the snapped actor, with and without a
    radio (stale copies through HeldCopies)."""
    actor = load_model(N10)[0]
    snapped = snap(actor)
    world = World(10, radio=RadioConfig(loss=0.3, latency=1))
    world.reset(resolve("all", 10), seed=7, episodes=4)
    h = torch.randn(4, 10, actor.hidden) * 0.3
    obs = observe(world)
    got = qat_forward(actor, obs.node, obs.edge, obs.mask, h)
    want = snapped(obs.node, obs.edge, obs.mask, h)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, atol=2e-5, rtol=0)
    hist = MessageHistory(4, 10, actor.hidden)
    hist.m0.normal_()
    hist.m1.normal_()
    world.step(torch.zeros(4, 10, 2, dtype=world.dtype))
    obs = observe(world, history=hist)
    got = qat_forward(actor, obs.node, obs.edge, obs.mask, h, obs.copies)
    want = snapped(obs.node, obs.edge, obs.mask, h, obs.copies)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, atol=2e-5, rtol=0)


def test_qat_gradients_reach_every_grid_weight():
    actor = load_model(N10)[0]
    world = World(10)
    world.reset(resolve("all", 10), seed=3, episodes=4)
    obs = observe(world)
    mu, _ = qat_forward(actor, obs.node, obs.edge, obs.mask, torch.randn(4, 10, actor.hidden) * 0.3)
    mu.square().sum().backward()
    for name, p in actor.named_parameters():
        if name != "log_std":
            assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_distillation_steps_reduce_the_loss_on_a_rollout():
    """A perturbed student has a clear gap to the teacher; a few steps on one rollout shrink it."""
    teacher = load_model(N10)[0]
    student = copy.deepcopy(teacher)
    torch.manual_seed(2)
    with torch.no_grad():
        for p in student.parameters():
            p.add_(0.02 * torch.randn_like(p))
    cfg = replace(TINY, radio="off")
    roll, _ = qa.collect(student, teacher, World(10), resolve("all", 10), cfg, seed=0)
    eps = torch.arange(cfg.envs)
    opt = torch.optim.Adam(student.parameters(), lr=1e-3)
    before = float(qa.chunk_loss(student, roll, 0, eps, cfg).detach())
    for _ in range(10):
        opt.zero_grad()
        qa.chunk_loss(student, roll, 0, eps, cfg).backward()
        opt.step()
    after = float(qa.chunk_loss(student, roll, 0, eps, cfg).detach())
    assert after < 0.5 * before, (before, after)


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("qat") / "straight"
    return out, run_qat(out, TINY)


def test_run_writes_a_snapped_model_with_the_original_meta(straight_run):
    out, path = straight_run
    actor, meta = load_model(path)
    original, orig_meta = load_model(N10)
    assert_same_grid(weight_grid(actor), weight_grid(snap(actor)))
    for field in ("n_train", "shapes", "teacher", "stage", "iteration"):
        assert meta[field] == orig_meta[field], field
    info = meta["quant_aware"]
    assert info["grid"] == "int8-per-row" and info["from"] == orig_meta["hash"]
    assert info["steps"] == TINY.iterations * 6
    assert meta["hash"] != orig_meta["hash"]
    log = (out / "train.log").read_text()
    assert "qat iteration 1:" in log and (out / "qat_last.pt").exists()


def test_resume_is_bit_identical(straight_run, tmp_path):
    _, straight = straight_run
    out = tmp_path / "resumed"
    run_qat(out, replace(TINY, iterations=1))
    path = run_qat(out, TINY, resume=True)
    assert "resumed after iteration 0" in (out / "train.log").read_text()
    a, b = load_model(straight)[0].state_dict(), load_model(path)[0].state_dict()
    for name in a:
        assert torch.equal(a[name], b[name]), name


def test_command_line(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["--model", str(N10), "--out", str(out), "--envs", "2", "--horizon", "10", "--iterations", "1",
            "--chunk", "10", "--batch-episodes", "2", "--eval-episodes", "0", "--radio", "random",
            "--no-held-out"]
    assert qa.main(argv) == 0
    assert capsys.readouterr().out.strip() == str(out / "model.pt")
    meta = load_model(out / "model.pt")[1]
    assert meta["quant_aware"]["config"]["radio"] == "random" and meta["quant_aware"]["steps"] == 1


def test_keep_best_saves_the_lowest_held_out_gap(tmp_path):
    out = tmp_path / "best"
    path = run_qat(out, replace(TINY, iterations=3, held_out=True, lr=3e-3))
    recs = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]
    best = min(recs, key=lambda r: r["held_out_gap"])
    info = load_model(path)[1]["quant_aware"]
    assert info["iteration"] == best["iteration"] and info["held_out_gap"] == best["held_out_gap"]
    assert info["steps"] == best["steps"]
