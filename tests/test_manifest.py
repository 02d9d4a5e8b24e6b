"""toolchain/manifest.py: the export manifest's one writer and one reader.  A folder the reader
refuses is named with the field at fault; the writer refuses what the reader would; the ONNX
stage table the runtime calls is the one the export builds and records."""

from __future__ import annotations

import json

import pytest

from swarmform.toolchain import manifest
from swarmform.toolchain.onnx_stages import STAGES


@pytest.fixture(scope="module")
def folder(n10_export):
    return n10_export("f32")


def _copy(folder, tmp_path, edit):
    doc = json.loads((folder / manifest.FILE).read_text())
    edit(doc)
    (tmp_path / manifest.FILE).write_text(json.dumps(doc))
    return tmp_path


def test_an_export_reads_back(folder):
    man = manifest.read(folder)
    assert man.scheme == "f32" and man.doc["format_version"] == manifest.VERSION
    assert man.model_file.is_file() and len(man.model_hash) == 64
    assert man.hidden == man.doc["dims"]["hidden"] and man.k_max == 16


@pytest.mark.parametrize("edit,field", [
    (lambda d: d.update(format_version=1), "format_version"),
    (lambda d: d.update(format="something-else"), "format"),
    (lambda d: d["model"].pop("hash"), "model.hash"),
    (lambda d: d["dims"].update(hidden="32"), "dims.hidden"),
    (lambda d: d.update(scheme="int4"), "scheme"),
    (lambda d: d["onnx"]["stages"]["b"].pop("inputs"), "onnx.stages.b"),
])
def test_a_bad_manifest_is_refused_with_the_field_named(folder, tmp_path, edit, field):
    bad = _copy(folder, tmp_path, edit)
    with pytest.raises(manifest.ManifestError, match=f"manifest.json: field '{field}'"):
        manifest.read(bad)


def test_missing_and_broken_files_name_the_file(tmp_path):
    with pytest.raises(manifest.ManifestError, match="manifest.json: no such file"):
        manifest.read(tmp_path)
    (tmp_path / manifest.FILE).write_bytes(b"\xff\xfe not json")
    with pytest.raises(manifest.ManifestError, match="manifest.json: not JSON"):
        manifest.read(tmp_path)


def test_the_writer_refuses_what_the_reader_would(folder, tmp_path):
    doc = json.loads((folder / manifest.FILE).read_text())
    del doc["model"]["n_train"]
    with pytest.raises(manifest.ManifestError, match="model.n_train"):
        manifest.write(tmp_path, doc)
    assert not (tmp_path / manifest.FILE).exists()  # nothing half-written


def test_the_onnx_graphs_have_the_names_the_runtime_calls(folder):
    import onnx

    man = manifest.read(folder)
    for stage, want in STAGES.items():
        entry = man.onnx_stage(stage)
        graph = onnx.load(str(entry["file"])).graph
        assert tuple(i.name for i in graph.input) == want.inputs == tuple(entry["inputs"])
        assert tuple(o.name for o in graph.output) == want.outputs == tuple(entry["outputs"])


def test_an_onnx_table_that_differs_is_refused(folder, tmp_path):
    import shutil

    for f in folder.iterdir():
        shutil.copy(f, tmp_path / f.name)
    doc = json.loads((folder / manifest.FILE).read_text())
    doc["onnx"]["stages"]["a"]["outputs"] = ["message"]
    (tmp_path / manifest.FILE).write_text(json.dumps(doc))
    from swarmform.toolchain.onnx_stages import OnnxStages

    with pytest.raises(manifest.ManifestError, match="onnx.stages.a"):
        OnnxStages(manifest.read(tmp_path))
