"""The model file: round trip, and a ModelFileError naming the field for every kind of bad file."""

from __future__ import annotations

import os

import pytest
import torch

from swarmform.hil_sim.errors import InputError
from swarmform.trainer.actor import ARCH, Actor
from swarmform.trainer.checkpoint import (
    FORMAT,
    ModelFileError,
    atomic_save,
    expected_fields,
    load_model,
    save_model,
    weights_hash,
)
from swarmform.trainer.contract import CONTRACT_VERSION

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _actor(seed: int = 0, hidden: int = 32) -> Actor:
    torch.manual_seed(seed)
    actor = Actor(hidden=hidden)
    with torch.no_grad():
        for p in actor.parameters():
            p.normal_(0.0, 0.3)
    return actor


@pytest.fixture
def saved(tmp_path):
    actor = _actor()
    path = tmp_path / "model.pt"
    save_model(path, actor, stage="bc", n_train=10, valid={"succ@0.25d": 0.5})
    return actor, path


def _rewrite(path, **changes):
    doc = torch.load(path, map_location="cpu", weights_only=True)
    doc.update(changes)
    torch.save(doc, path)
    return doc


def _error(path) -> str:
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    msg = str(info.value)
    assert str(path) in msg  # every message names the file
    return msg


def test_round_trip(saved):
    actor, path = saved
    loaded, meta = load_model(path)
    assert set(loaded.state_dict()) == set(actor.state_dict())
    for name, t in actor.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], t), name
    assert meta["hash"] == weights_hash(actor) == weights_hash(loaded)
    assert meta["stage"] == "bc" and meta["n_train"] == 10 and meta["valid"] == {"succ@0.25d": 0.5}
    assert meta["format"] == FORMAT and meta["arch"] == ARCH
    assert meta["contract_version"] == CONTRACT_VERSION
    assert "state_dict" not in meta
    assert not loaded.training
    # the same weights give the same outputs
    x = torch.randn(1, 3, loaded.node_dim)
    e = torch.randn(1, 3, 3, loaded.edge_dim)
    m = torch.ones(1, 3, 3, dtype=torch.bool)
    h = torch.randn(1, 3, 32)
    with torch.no_grad():
        assert torch.equal(actor(x, e, m, h)[0], loaded(x, e, m, h)[0])


def test_round_trip_other_hidden(tmp_path):
    actor = _actor(hidden=16)
    save_model(tmp_path / "m.pt", actor)
    loaded, meta = load_model(tmp_path / "m.pt")
    assert loaded.hidden == 16 and meta["hidden"] == 16
    assert weights_hash(loaded) == weights_hash(actor)


def test_hash_depends_on_every_weight():
    a = _actor()
    h0 = weights_hash(a)
    assert weights_hash(_actor()) == h0  # deterministic
    with torch.no_grad():
        a.gru.bias_hh[3] += 1e-6
    assert weights_hash(a) != h0


def test_model_file_error_is_an_input_error():
    assert issubclass(ModelFileError, InputError)


@pytest.mark.parametrize("field,value", [("contract_version", CONTRACT_VERSION + 1), ("arch", "mlp"),
                                         ("format_version", 99), ("node_dim", 44), ("k_max", 8)])
def test_wrong_field_is_named(saved, field, value):
    _, path = saved
    _rewrite(path, **{field: value})
    msg = _error(path)
    assert repr(field) in msg
    assert repr(value) in msg


def test_wrong_format(saved):
    _, path = saved
    _rewrite(path, format="something-else")
    assert "'format'" in _error(path)


def test_missing_field_is_named(saved):
    _, path = saved
    doc = torch.load(path, map_location="cpu", weights_only=True)
    del doc["contract_version"]
    torch.save(doc, path)
    assert "'contract_version'" in _error(path)


def test_wrong_hidden(saved):
    _, path = saved
    _rewrite(path, hidden=64)  # the weights are 32 wide
    msg = _error(path)
    assert "'hidden'" in msg or "'state_dict'" in msg


def test_nan_weight(saved):
    actor, path = saved
    sd = {k: v.clone() for k, v in actor.state_dict().items()}
    sd["gat1.u.weight"][0, 0] = float("nan")
    _rewrite(path, state_dict=sd)
    msg = _error(path)
    assert "NaN" in msg and "gat1.u.weight" in msg


def test_tampered_weight_with_old_hash(saved):
    actor, path = saved
    sd = {k: v.clone() for k, v in actor.state_dict().items()}
    sd["head.weight"][1, 5] += 0.01
    _rewrite(path, state_dict=sd)  # the hash field is still that of the original weights
    assert "'hash'" in _error(path)


def test_missing_weight(saved):
    actor, path = saved
    sd = {k: v for k, v in actor.state_dict().items() if k != "enc1.bias"}
    _rewrite(path, state_dict=sd)
    msg = _error(path)
    assert "'state_dict'" in msg and "enc1.bias" in msg


def test_random_bytes(tmp_path):
    path = tmp_path / "junk.pt"
    path.write_bytes(os.urandom(4096))
    assert "not a swarmform model file" in _error(path)


def test_not_a_dict(tmp_path):
    path = tmp_path / "list.pt"
    torch.save([1, 2, 3], path)
    assert "'format'" in _error(path)


def test_missing_file(tmp_path):
    path = tmp_path / "absent.pt"
    assert "no such model file" in _error(path)


def test_atomic_save_leaves_no_tmp(tmp_path):
    path = tmp_path / "sub" / "ckpt.pt"
    atomic_save({"a": torch.arange(3)}, path)
    atomic_save({"a": torch.arange(4)}, path)  # overwriting too
    assert sorted(p.name for p in path.parent.iterdir()) == ["ckpt.pt"]
    assert torch.equal(torch.load(path, weights_only=True)["a"], torch.arange(4))
    save_model(tmp_path / "sub" / "model.pt", _actor())
    assert not list(tmp_path.rglob("*.tmp"))
    assert expected_fields(_actor())["hidden"] == 32


@pytest.mark.parametrize("field,value", [("hidden", "abc"), ("hidden", None), ("hidden", -1),
                                         ("state_dict", "not a dict")])
def test_malformed_field_is_a_model_file_error(saved, field, value):
    _, path = saved
    _rewrite(path, **{field: value})
    assert repr(field) in _error(path)


def _v1_doc(actor: Actor) -> dict:
    """A contract-v1 model file's document: the v2 actor without its msg_age columns."""
    sd = {k: v.clone() for k, v in actor.state_dict().items()}
    for key in ("gat1.u.weight", "gat2.u.weight"):
        sd[key] = sd[key][:, :-1].clone()
    return {"format": FORMAT, "format_version": 1, "arch": ARCH, "contract_version": 1, "hidden": 32,
            "node_dim": 45, "edge_dim": 19, "n_max": 32, "k_max": 16, "hash": "v1hash", "stage": "bc",
            "n_train": 10, "state_dict": sd}


def test_v1_file_is_refused_naming_the_field_and_the_way_out(tmp_path):
    path = tmp_path / "old.pt"
    torch.save(_v1_doc(_actor()), path)
    msg = _error(path)
    assert "'contract_version' is 1" in msg and "upgrade-model" in msg


def test_upgrade_v1_gives_the_same_outputs_whatever_the_ages(tmp_path):
    from swarmform.cli import main
    from swarmform.trainer.contract import with_age

    actor = _actor(3)
    with torch.no_grad():
        for key in ("gat1", "gat2"):
            getattr(actor, key).u.weight[:, -1] = 0.0  # what a v1 actor is, seen as v2
    src, dst = tmp_path / "old.pt", tmp_path / "new.pt"
    torch.save(_v1_doc(actor), src)
    assert main(["upgrade-model", str(src), "--out", str(dst)]) == 0
    new, meta = load_model(dst)
    assert meta["upgraded_from"] == "v1hash" and meta["contract_version"] == CONTRACT_VERSION
    x, e = torch.randn(2, 4, new.node_dim), torch.randn(2, 4, 4, new.edge_dim)
    m, h = torch.rand(2, 4, 4) > 0.3, torch.randn(2, 4, 32)
    with torch.no_grad():
        want = actor(x, e, m, h)[0]
        for age in (0.0, 1.0, 3.0):  # the age column is read with weight 0
            aged = with_age(e, torch.full((2, 4, 4), age), m)
            assert torch.allclose(new(x, aged, m, h)[0], want, atol=1e-6)
    assert main(["upgrade-model", str(dst), "--out", str(tmp_path / "again.pt")]) == 2  # a v2 file: refused
