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

from swarmform.spec.errors import InputError
from swarmform.spec.features import CONTRACT_VERSION, EDGE_DIM, K_MAX, NODE_DIM
from swarmform.spec.limits import TEAM_MAX

from .actor import ARCH, Actor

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
            "edge_dim": EDGE_DIM, "n_max": TEAM_MAX, "k_max": K_MAX}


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


def load_model(path: str | Path) -> tuple[Actor, dict]:
    path = Path(path)
    doc = _load_doc(path)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ModelFileError(f"{path}: field 'format' is {got!r}, expected {FORMAT!r}")
    if doc.get("contract_version") in (1, 2) and CONTRACT_VERSION == 3:
        raise ModelFileError(f"{path}: field 'contract_version' is {doc['contract_version']}, this swarmform "
                             "reads 3 (v3 replaces the role one-hot over 32 slots by the slot's point in "
                             "the robot's own frame, which no v1 or v2 weights know how to read); train a "
                             "v3 model: `swarmform train`, or use the shipped models/n10.pt, n21.pt, n28.pt")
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
