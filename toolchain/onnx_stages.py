"""The export's three ONNX stage graphs in onnxruntime: their names and I/O, and a runner.

STAGES is the one table of the graphs' file names, inputs and outputs: export/onnx_graph.py builds
graphs with exactly these (a test holds it to that), the manifest records them, and this runner
calls them by the names the manifest gives.  Float32 throughout; the action is tanh'd.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .manifest import Manifest, ManifestError


@dataclass(frozen=True)
class Stage:
    file: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]


STAGES = {
    "a": Stage("policy_a.onnx", ("node",), ("m0",)),
    "b": Stage("policy_b.onnx", ("m0_own", "m0_nbr", "edge", "mask"), ("m1",)),
    "c": Stage("policy_c.onnx", ("m1_own", "m1_nbr", "edge", "mask", "h"), ("action", "h_out")),
}


def manifest_entry() -> dict:
    """The manifest's onnx.stages field."""
    return {s: {"file": st.file, "inputs": list(st.inputs), "outputs": list(st.outputs)}
            for s, st in STAGES.items()}


class OnnxStages:
    """policy_a/b/c.onnx of one export, batched over boards (leading axis B), one thread."""

    def __init__(self, man: Manifest, check: bool = False):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.log_severity_level = 3
        self.io, self._run = {}, {}
        for s, want in STAGES.items():
            st = man.onnx_stage(s)
            if (tuple(st["inputs"]), tuple(st["outputs"])) != (want.inputs, want.outputs):
                raise ManifestError(f"{man.folder / 'manifest.json'}: field 'onnx.stages.{s}' names "
                                    f"inputs {st['inputs']} and outputs {st['outputs']}, this swarmform "
                                    f"calls {list(want.inputs)} -> {list(want.outputs)}")
            path: Path = st["file"]
            try:
                if check:
                    import onnx

                    onnx.checker.check_model(str(path), full_check=True)
                sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
            except Exception as exc:  # onnx and onnxruntime raise their own kinds for a broken graph
                raise ManifestError(f"{path}: not a loadable ONNX graph ({exc})") from None
            self._run[s] = sess.run
            self.io[s] = want

    def _call(self, s: str, *args):
        st = self.io[s]
        feed = {n: (a.astype(bool) if n == "mask" else a.astype(np.float32, copy=False))
                for n, a in zip(st.inputs, args, strict=True)}
        return self._run[s](list(st.outputs), feed)

    def stage_a(self, node):
        return self._call("a", node)[0]

    def stage_b(self, m0_own, m0_nbr, edge, mask):
        return self._call("b", m0_own, m0_nbr, edge, mask)[0]

    def stage_c(self, m1_own, m1_nbr, edge, mask, h):
        a, h2 = self._call("c", m1_own, m1_nbr, edge, mask, h)
        return a, h2
