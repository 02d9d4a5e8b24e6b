"""The C observation builder (firmware/core/obs.c) against the contract's Python definition
(trainer.contract.build_node / build_edges / keep_nearest / with_age) on random robots, including
more neighbours than K_MAX, equal distances, missing messages and slots outside the team."""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest
import torch

from swarmform.export.quantize import EDGE_BITS
from swarmform.export.verify import to_fixed
from swarmform.spec import features
from swarmform.spec.limits import TEAM_MAX
from swarmform.trainer import contract

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
K, ND, ED = features.K_MAX, features.NODE_DIM, features.EDGE_DIM
F32, U8 = np.float32, np.uint8


@pytest.fixture(scope="module")
def clib(n10_export):
    from tools import require

    require("gcc")
    from swarmform.toolchain.host import CORE, compile_shared

    out = n10_export("f32")
    src = [CORE / "obs.c", HERE / "native" / "host_obs.c"]
    lib = ctypes.CDLL(str(compile_shared(src, [CORE, out], "obs")))
    assert (lib.host_k_max(), lib.host_node_dim(), lib.host_edge_dim()) == (K, ND, ED)
    return lib


def _p(a):
    return a.ctypes.data_as(ctypes.c_void_p)


def c_observe(lib, r):
    keep, mask = np.zeros(K, U8), np.zeros(K, U8)
    node, edge = np.zeros(ND, F32), np.zeros((K, ED), F32)
    args = [np.ascontiguousarray(r[k], dt) for k, dt in (
        ("rel_pos", F32), ("rel_heading", F32), ("vel_body", F32), ("prev_action", F32), ("z", F32),
        ("target", F32), ("msg_v", F32), ("msg_z", F32), ("msg_slot", U8), ("msg_q", F32), ("have", U8),
        ("q", F32))]
    k = lib.host_observe(len(r["rel_heading"]), *map(_p, args), int(r["team_size"]), _p(keep), _p(node),
                         _p(edge), _p(mask))
    return keep[:k], node, edge, mask


def py_observe(r):
    """The contract, as trainer/observe.py applies it to one robot (batch of 1).  One padding row
    (mask False, as in a batch) is appended: the contract's reductions need a non-empty axis."""
    n = len(r["rel_heading"])
    r = {k: (np.concatenate([v, np.zeros((1, *np.shape(v)[1:]), np.asarray(v).dtype)])
             if k in ("rel_pos", "rel_heading", "msg_v", "msg_z", "msg_slot", "msg_q", "have") else v)
         for k, v in r.items()}
    t = lambda x, dt=torch.float32: torch.as_tensor(np.asarray(x), dtype=dt)[None]
    rel_pos = t(r["rel_pos"])
    dist = torch.sqrt((rel_pos**2).sum(-1))
    kept = contract.keep_nearest(torch.arange(n + 1)[None] < n, dist)
    m = kept.to(torch.float32)
    node = contract.build_node(t(r["vel_body"]), t(r["prev_action"]), t(r["z"]), t(r["target"]),
                               kept, dist * m, rel_pos * m.unsqueeze(-1))
    valid = t(r["have"], torch.bool) & (t(r["msg_slot"], torch.long) < r["team_size"])
    dq = (np.asarray(r["msg_q"], F32) - np.asarray(r["q"], F32)).astype(F32)  # as obs.c, in float32
    d_des = t(np.sqrt(dq[:, 0] * dq[:, 0] + dq[:, 1] * dq[:, 1]))
    edge = contract.build_edges(kept & valid, rel_pos, t(r["rel_heading"]), t(r["vel_body"]),
                                t(r["msg_v"]), t(r["msg_z"]), d_des)
    return kept[0].numpy(), (kept & valid)[0].numpy(), node[0].numpy(), edge[0].numpy()


def robot(rng, n: int, team_size: int):
    r_comm = contract.DEFAULT.r_comm
    rel = rng.uniform(-r_comm, r_comm, (n, 2)).astype(F32)
    close = rng.random(n) < 0.2  # some inside the contact zone, so risk_near / risk_front fire
    rel[close] *= 0.02
    if n > 3:
        rel[1] = rel[0][::-1]  # an equal distance: the tie goes to the lower index
    return {"rel_pos": rel.reshape(n, 2), "rel_heading": rng.uniform(-np.pi, np.pi, n).astype(F32),
            "vel_body": rng.normal(0, 0.1, 2).astype(F32), "prev_action": rng.uniform(-1, 1, 2).astype(F32),
            "z": rng.normal(0, 1, 4).astype(F32), "slot": int(rng.integers(0, team_size)),
            # own slot's point in the body frame: inside and beyond the clip
            "target": rng.uniform(-0.3, 0.3, 2).astype(F32),
            "msg_v": rng.normal(0, 0.1, (n, 2)).astype(F32), "msg_z": rng.normal(0, 1, (n, 4)).astype(F32),
            "msg_slot": rng.integers(0, team_size + 2, n).astype(U8),  # some not in the team: dropped
            "msg_q": rng.uniform(-0.5, 0.5, (n, 2)).astype(F32),  # the senders' slots' points
            "have": (rng.random(n) < 0.85).astype(U8),  # some messages missed the deadline
            "q": rng.uniform(-0.5, 0.5, 2).astype(F32), "team_size": team_size}


@pytest.mark.parametrize("seed", range(6))
def test_matches_the_contract_on_random_robots(clib, seed):
    rng = np.random.default_rng(seed)
    for _ in range(60):
        team = int(rng.integers(1, TEAM_MAX + 1))
        n = int(rng.integers(0, min(team + 4, 40)))
        r = robot(rng, n, team)
        keep, node, edge, mask = c_observe(clib, r)
        kept, valid, node_py, edge_py = py_observe(r)
        assert list(keep) == list(np.flatnonzero(kept)), "nearest-K_MAX selection"
        np.testing.assert_allclose(node, node_py, rtol=1e-5, atol=1e-6)
        assert list(mask[:len(keep)]) == list(valid[keep]) and not mask[len(keep):].any()
        np.testing.assert_allclose(edge[:len(keep)], edge_py[keep], rtol=1e-5, atol=1e-6)
        assert not edge[len(keep):].any()


def test_alone_and_crowded(clib):
    rng = np.random.default_rng(99)
    alone = robot(rng, 0, 5)
    _, node, _, mask = c_observe(clib, alone)
    assert node[features.table_rows(features.NODE_FEATURES)[1][1]] == pytest.approx(
        contract.DEFAULT.r_comm / contract.DEFAULT.d)  # nn_dist is r_comm when alone
    assert not mask.any()
    crowd = robot(rng, 30, 32)
    crowd["rel_pos"][:] = rng.uniform(-0.01, 0.01, (30, 2))  # all touching: risk_near capped at 4
    keep, node, _, _ = c_observe(clib, crowd)
    _, _, node_py, _ = py_observe(crowd)
    assert len(keep) == K
    np.testing.assert_allclose(node, node_py, rtol=1e-5, atol=1e-6)


def test_broken_readings_are_never_neighbours(clib):
    r = robot(np.random.default_rng(3), 6, 8)
    r["rel_pos"][2] = [np.nan, 0.1]
    r["rel_pos"][4] = [np.inf, 0.0]
    keep, node, edge, _ = c_observe(clib, r)
    assert 2 not in keep and 4 not in keep and len(keep) == 4
    assert np.isfinite(node).all() and np.isfinite(edge).all()


def test_set_age_is_the_contracts_with_age(clib):
    """obs_set_age writes msg_age as with_age does (age / A_MAX where masked, 0 elsewhere), bit
    for bit, and leaves every other feature alone."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        edge = rng.normal(0, 1, (K, ED)).astype(F32)
        age = rng.integers(0, features.A_MAX + 1, K).astype(U8)
        mask = (rng.random(K) < 0.6).astype(U8)
        got = edge.copy()
        clib.obs_set_age(_p(got), _p(age), _p(mask))
        want = contract.with_age(torch.from_numpy(edge), torch.from_numpy(age.astype(np.int64)),
                                 torch.from_numpy(mask.astype(bool))).numpy()
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got[:, :-1], edge[:, :-1])
    assert set(np.unique(got[:, -1])) <= {0.0, F32(1 / 3), F32(2 / 3), 1.0}


def _hard_floats() -> np.ndarray:
    """Values where a bit-level rounding goes wrong if it can: exact ties at every step size (to
    even, both signs), their float neighbours, subnormals, zeros, the saturation edges, inf."""
    rng = np.random.default_rng(0)
    ties = np.concatenate([(np.arange(-40, 40) + 0.5) * 2.0**-k for k in range(0, 20)])
    x = np.concatenate([rng.normal(0, 3, 2000), rng.normal(0, 1e-4, 500), ties,
                        [0.0, -0.0, 1e-45, -1e-45, 1e-40, 1e9, -1e9, 8.0, -8.0, 7.99999, 16.0, 32768.0]])
    x = x.astype(F32)
    return np.concatenate([x, np.nextafter(x, F32(np.inf)), np.nextafter(x, F32(-np.inf)),
                           np.array([np.inf, -np.inf], F32)])


def test_quantize_matches_the_int8_boards_form(clib):
    """obs_quantize rounds from the float's bits: it must equal lrint of the scaled, clipped value
    (verify.to_fixed, numpy's rint: to nearest, ties to even) for every float, node and edge form."""
    x = _hard_floats()
    for frac in (0, 8, 12, 14, 15, 20, 24):
        q = np.zeros(x.size, np.int16)
        clib.host_quantize(_p(x), x.size, frac, _p(q))
        np.testing.assert_array_equal(q, to_fixed(x, frac))
        q32 = np.zeros(x.size, np.int32)
        clib.host_quantize_edge(_p(x), x.size, frac, _p(q32))
        np.testing.assert_array_equal(q32, to_fixed(x, frac, EDGE_BITS))
    nan = np.array([np.nan, -np.nan], F32)
    q = np.ones(2, np.int16)
    clib.host_quantize(_p(nan), 2, 12, _p(q))
    assert q.tolist() == [0, 0]  # NaN -> 0: never a wild actuator


def test_ties_at_the_cut_go_to_the_lower_index(clib):
    """20 neighbours at exactly 1 m, then 2 nearer ones: the 14 lowest-indexed of the tied stay."""
    ring = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]] * 5, F32)
    r = robot(np.random.default_rng(5), 22, 32)
    r["rel_pos"] = np.concatenate([ring, [[0.5, 0.0], [0.0, -0.5]]]).astype(F32)
    keep, *_ = c_observe(clib, r)
    kept, *_ = py_observe(r)
    assert list(keep) == [*range(K - 2), 20, 21] == list(np.flatnonzero(kept))
