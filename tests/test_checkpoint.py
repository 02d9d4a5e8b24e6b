"""The model file: round trip, and a ModelFileError naming the field for every kind of bad file."""

from __future__ import annotations

import os

import pytest
import torch

from swarmform.spec.errors import InputError
from swarmform.spec.features import CONTRACT_VERSION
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


def _old_doc(actor: Actor, version: int) -> dict:
    """A model file of an earlier contract: v2 read a one-hot role over 32 slots (node_dim 45), v1
    also lacked msg_age (edge_dim 19)."""
    sd = {k: v.clone() for k, v in actor.state_dict().items()}
    sd["enc1.weight"] = torch.zeros(32, 45)
    return {"format": FORMAT, "format_version": 1, "arch": ARCH, "contract_version": version, "hidden": 32,
            "node_dim": 45, "edge_dim": 20 if version == 2 else 19, "n_max": 32, "k_max": 16,
            "hash": f"v{version}hash", "stage": "bc", "n_train": 10, "state_dict": sd}


@pytest.mark.parametrize("version", [1, 2])
def test_an_older_contracts_file_is_refused_naming_the_field_and_the_way_out(tmp_path, version):
    path = tmp_path / "old.pt"
    torch.save(_old_doc(_actor(), version), path)
    msg = _error(path)
    assert f"'contract_version' is {version}" in msg and "swarmform train" in msg
