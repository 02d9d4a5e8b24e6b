"""An export folder's manifest.json: its one writer and its one reader.

`swarmform export` writes it last (a folder without it is never a finished export); verify, the
firmware build and every runtime backend read it through `read`, which checks the format, the
version and each field it hands out, and names the file and field at fault.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from swarmform.spec.errors import InputError
from swarmform.spec.limits import SCHEMES

FILE = "manifest.json"
# the generated C an export folder holds for the firmware build (contract, then model)
C_FILES = ("policy_contract.h", "policy_model.h", "policy_model.c")
FORMAT = "swarmform-export"
# 2: policy_contract.h beside policy_model.h; onnx.stages name each graph's inputs and outputs
VERSION = 2

# field path -> type, for every field a reader relies on
FIELDS: dict[str, type] = {
    "format": str, "format_version": int, "scheme": str, "target": str,
    "model.file": str, "model.hash": str, "model.contract_version": int, "model.n_train": int,
    "dims.hidden": int, "dims.node_dim": int, "dims.edge_dim": int, "dims.n_max": int, "dims.k_max": int,
    "onnx.stages": dict, "quant": dict, "files": dict,
}


class ManifestError(InputError):
    """A manifest.json that is missing, not JSON, of another format or version, or lacks a field."""


def _get(doc: dict, dotted: str):
    cur = doc
    for key in dotted.split("."):
        if not isinstance(cur, dict) or key not in cur:
            raise KeyError(dotted)
        cur = cur[key]
    return cur


def check(doc, path: Path) -> dict:
    """doc, if it is a manifest this code can read; ManifestError naming path and field if not."""
    if not isinstance(doc, dict):
        raise ManifestError(f"{path}: not a JSON object")
    if doc.get("format") != FORMAT:
        raise ManifestError(f"{path}: field 'format' is {doc.get('format')!r}, expected {FORMAT!r} "
                            "(not a `swarmform export` folder)")
    if doc.get("format_version") != VERSION:
        raise ManifestError(f"{path}: field 'format_version' is {doc.get('format_version')!r}, this "
                            f"swarmform reads version {VERSION}; export the model again")
    for dotted, kind in FIELDS.items():
        try:
            value = _get(doc, dotted)
        except KeyError:
            raise ManifestError(f"{path}: field '{dotted}' missing") from None
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise ManifestError(f"{path}: field '{dotted}' is {value!r}, expected {kind.__name__}")
    if doc["scheme"] not in SCHEMES:
        raise ManifestError(f"{path}: field 'scheme' is {doc['scheme']!r}, expected one of {tuple(SCHEMES)}")
    for stage, st in doc["onnx"]["stages"].items():
        if not (isinstance(st, dict) and isinstance(st.get("file"), str)
                and all(isinstance(st.get(k), list) for k in ("inputs", "outputs"))):
            raise ManifestError(f"{path}: field 'onnx.stages.{stage}' needs file, inputs and outputs")
    return doc


@dataclass(frozen=True)
class Manifest:
    """What an export folder holds, checked."""

    folder: Path
    doc: dict

    @property
    def scheme(self) -> str:
        return self.doc["scheme"]

    @property
    def model_hash(self) -> str:
        return self.doc["model"]["hash"]

    @property
    def contract_version(self) -> int:
        return self.doc["model"]["contract_version"]

    @property
    def hidden(self) -> int:
        return self.doc["dims"]["hidden"]

    @property
    def k_max(self) -> int:
        return self.doc["dims"]["k_max"]

    @property
    def model_file(self) -> Path:
        """The checkpoint the export was made from (copied into the folder)."""
        path = self.folder / self.doc["model"]["file"]
        if not path.is_file():
            raise ManifestError(f"{self.folder / FILE}: field 'model.file' ({self.doc['model']['file']!r}) "
                                f"names no file in {self.folder}")
        return path

    def onnx_stage(self, stage: str) -> dict:
        """{"file": Path, "inputs": [...], "outputs": [...]} of one stage graph."""
        st = self.doc["onnx"]["stages"].get(stage)
        if st is None:
            raise ManifestError(f"{self.folder / FILE}: field 'onnx.stages.{stage}' missing")
        path = self.folder / st["file"]
        if not path.is_file():
            raise ManifestError(f"{path}: no such file (manifest field 'onnx.stages.{stage}.file')")
        return {"file": path, "inputs": list(st["inputs"]), "outputs": list(st["outputs"])}


def read(folder: Path) -> Manifest:
    folder = Path(folder)
    path = folder / FILE
    if not path.is_file():
        raise ManifestError(f"{path}: no such file (is {folder} a `swarmform export` folder?)")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ManifestError(f"{path}: not JSON ({exc})") from None
    return Manifest(folder, check(doc, path))


def write(folder: Path, doc: dict) -> dict:
    """Check doc as `read` would, then write it atomically (the export's last step); returns the
    document written (with its format and version)."""
    folder = Path(folder)
    path = folder / FILE
    doc = {"format": FORMAT, "format_version": VERSION, **doc}
    check(doc, path)
    tmp = folder / (FILE + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, path)
    return doc
