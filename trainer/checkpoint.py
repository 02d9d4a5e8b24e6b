"""The model file: a versioned checkpoint of the actor that export and runtime can trust.

A model file is a torch.save'd dict with plain metadata beside the weights.  load_model() checks
every field that decides how the weights are read and names the one that differs.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path

import torch

from swarmform.hil_sim.errors import InputError

from .actor import ARCH, Actor
from .contract import CONTRACT_VERSION, EDGE_DIM, K_MAX, NODE_DIM, ROLE_SLOTS

FORMAT = "swarmform-model"
FORMAT_VERSION = 1


class ModelFileError(InputError):
    """A model file that cannot be used; the message names the file and the field."""


def weights_hash(actor: Actor) -> str:
    """sha256 over the actor's tensors in a fixed order: the model hash the firmware reports."""
    h = hashlib.sha256()
    for name, t in sorted(actor.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().to(torch.float32).contiguous().numpy().tobytes())
    return h.hexdigest()


def expected_fields(actor: Actor) -> dict:
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "arch": ARCH,
            "contract_version": CONTRACT_VERSION, "hidden": actor.hidden, "node_dim": NODE_DIM,
            "edge_dim": EDGE_DIM, "n_max": ROLE_SLOTS, "k_max": K_MAX}


def atomic_save(obj, path: str | Path) -> None:
    """Write to a temporary file beside `path`, then rename: a kill never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(obj, buf)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(buf.getvalue())
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def save_model(path: str | Path, actor: Actor, **meta) -> dict:
    doc = {**expected_fields(actor), "hash": weights_hash(actor), **meta,
           "state_dict": {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()}}
    atomic_save(doc, path)
    return doc


def load_model(path: str | Path) -> tuple[Actor, dict]:
    path = Path(path)
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such model file") from None
    except Exception as exc:  # torch raises many kinds for a file that is not a checkpoint
        raise ModelFileError(f"{path}: not a swarmform model file ({type(exc).__name__}: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ModelFileError(f"{path}: field 'format' is {got!r}, expected {FORMAT!r}")
    hidden = doc.get("hidden")
    if not isinstance(hidden, int) or isinstance(hidden, bool) or not 1 <= hidden <= 4096:
        raise ModelFileError(f"{path}: field 'hidden' is {hidden!r}, expected a positive layer width")
    actor = Actor(hidden=hidden)
    for field, want in expected_fields(actor).items():
        if doc.get(field) != want:
            raise ModelFileError(f"{path}: field {field!r} is {doc.get(field)!r}, this swarmform "
                                 f"reads {want!r}")
    try:
        actor.load_state_dict(doc["state_dict"])
    except (KeyError, RuntimeError, TypeError, AttributeError) as exc:
        raise ModelFileError(f"{path}: field 'state_dict' does not fit the {ARCH} actor: {exc}") from None
    for name, t in actor.state_dict().items():
        if not bool(torch.isfinite(t).all()):
            raise ModelFileError(f"{path}: weight {name!r} holds NaN or Inf")
    if doc.get("hash") != weights_hash(actor):
        raise ModelFileError(f"{path}: field 'hash' does not match the weights (file corrupted?)")
    actor.eval()
    meta = {k: v for k, v in doc.items() if k != "state_dict"}
    return actor, meta
