"""The model file: a versioned checkpoint of the actor that export and runtime can trust.

A model file is a torch.save'd dict with plain metadata beside the weights.  load_model() checks
every field that decides how the weights are read and names the one that differs.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import warnings
import zipfile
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


def _short_reason(exc: Exception) -> str:
    """What torch found wrong, in one line, without its advice: that advice includes re-loading with
    weights_only=False, which runs whatever code the file holds, and a model file never needs it."""
    text = str(exc)
    if "WeightsUnpickler error:" in text:
        text = text.split("WeightsUnpickler error:", 1)[1]
    text = re.sub(r"\[enforce fail at [^\]]*\]\s*\.?\s*", "", text)
    line = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    line = re.split(r"\.\s+(?:Please|Check|Re-running|Alternatively)\b", line)[0].rstrip(".")
    line = line.replace(" was not an allowed global by default", " (a Python object, not plain data)")
    if not line or "weights_only" in line:
        line = type(exc).__name__
    return line if len(line) <= 160 else line[:157] + "..."


def _load_doc(path: Path):
    """torch.load(weights_only=True) of a file that must be a swarmform model file; anything else is a
    ModelFileError that says what is wrong with the file (never how to load it unsafely)."""
    what = f"{path}: not a swarmform model file"
    if path.is_dir():
        raise ModelFileError(f"{path}: is a folder, not a model file")
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such model file") from None
    if size == 0:
        raise ModelFileError(f"{what} (the file is empty)")
    if not zipfile.is_zipfile(path):  # torch.save writes a zip archive; swarmform never wrote others
        raise ModelFileError(f"{what} (not a torch zip archive: {size:,} bytes of something else, "
                             "or a truncated file)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about pickle protocols of foreign files
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for an archive that is not a checkpoint
        kind = "unpickling failed" if "pickl" in type(exc).__name__.lower() else "unreadable torch archive"
        raise ModelFileError(f"{what} ({kind}: {_short_reason(exc)})") from None


def upgrade_v1(doc: dict) -> dict:
    """The explicit version path from contract v1 to v2: v2 appends one edge feature, msg_age, so a
    v1 actor becomes a v2 actor whose two edge projections get a zero column for it.  The upgraded
    actor computes exactly what the v1 actor did, whatever the ages; fine-tuning on the radio then
    teaches it to use them.  Returns a new v2 document (new hash; the v1 hash kept as `upgraded_from`)."""
    if doc.get("contract_version") != 1:
        raise ValueError(f"contract_version {doc.get('contract_version')!r}: only v1 files upgrade")
    sd = dict(doc["state_dict"])
    for key in ("gat1.u.weight", "gat2.u.weight"):
        w = sd[key]
        sd[key] = torch.cat([w, torch.zeros(w.shape[0], 1, dtype=w.dtype)], dim=1)
    actor = Actor(hidden=doc["hidden"])
    actor.load_state_dict(sd)
    meta = {k: v for k, v in doc.items() if k not in ("state_dict", *expected_fields(actor), "hash")}
    return {**expected_fields(actor), "hash": weights_hash(actor), **meta, "upgraded_from": doc["hash"],
            "state_dict": {k: v.detach().clone() for k, v in actor.state_dict().items()}}


def load_model(path: str | Path) -> tuple[Actor, dict]:
    path = Path(path)
    doc = _load_doc(path)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ModelFileError(f"{path}: field 'format' is {got!r}, expected {FORMAT!r}")
    if doc.get("contract_version") == 1 and CONTRACT_VERSION == 2:
        raise ModelFileError(f"{path}: field 'contract_version' is 1, this swarmform reads 2 (v2 adds "
                             "the msg_age edge feature); `swarmform upgrade-model` converts a v1 file "
                             "to an equivalent v2 one")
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
