"""One board behind a frame interface: wire frames in, wire frames out.

Every backend is the firmware's board core, board.c, built for the host (toolchain/board_lib.py):
one state machine, one frame decoder, one observation builder, the same ERROR frames.  The
backends differ only in who computes the three policy stages:

  native  the export's own C policy (policy.c + policy_model.c), the code that goes on an RP2040
  onnx    the export's policy_a/b/c.onnx in onnxruntime, float32
  torch   the checkpoint's actor.stage_a/b/c in torch, float32

An engine has `hello()`, `feed(wire, now_ms)`, `poll(now_ms)`, and the counters `errors` and
`ignored` (runtime/board.py relays frames between it and Zenoh).  The native and onnx paths
import neither torch's trainer nor export/; the torch backend loads trainer/ lazily.
"""

from __future__ import annotations

from pathlib import Path

from swarmform.spec import features
from swarmform.spec.errors import InputError
from swarmform.toolchain import board_lib, manifest
from swarmform.toolchain.board_lib import Board, CallbackBoard

BACKENDS = ("native", "onnx", "torch")
Engine = Board  # the frame interface every backend has


class EngineInputError(InputError):
    """A backend name, model folder or checkpoint an engine cannot run; names the file and field."""


def _contract_header(folder: Path) -> str:
    path = Path(folder) / board_lib.CONTRACT_HEADER
    if not path.is_file():
        raise EngineInputError(f"{path}: no such file (an export folder holds its contract header)")
    return path.read_text()


class _OnnxStages:
    backend = "onnx"

    def __init__(self, folder: Path):
        from swarmform.toolchain.onnx_stages import OnnxStages

        self.man = manifest.read(folder)
        self.run = OnnxStages(self.man)
        self.stage_a, self.stage_b, self.stage_c = self.run.stage_a, self.run.stage_b, self.run.stage_c
        d = self.man.doc["dims"]
        self.lib_args = (_contract_header(folder), self.man.hidden, self.man.model_hash, self.man.k_max,
                         d["node_dim"], d["edge_dim"])


class _TorchStages:
    """trainer.checkpoint.load_model -> actor.stage_a/b/c in float32, no grad; tanh'd action."""

    backend = "torch"

    def __init__(self, model: Path):
        import torch

        from swarmform.trainer import contract_c
        from swarmform.trainer.checkpoint import load_model

        model = Path(model)
        ckpt = manifest.read(model).model_file if model.is_dir() else model
        actor, meta = load_model(ckpt)
        self.torch, self.actor = torch, actor.float().eval()
        self.lib_args = (contract_c.header(), actor.hidden, str(meta["hash"]), features.K_MAX,
                         features.NODE_DIM, features.EDGE_DIM)

    def stage_a(self, node):
        with self.torch.no_grad():
            return self.actor.stage_a(self.torch.from_numpy(node)).numpy()

    def stage_b(self, m0_own, m0_nbr, edge, mask):
        t = self.torch.from_numpy
        with self.torch.no_grad():
            return self.actor.stage_b(t(m0_own), t(m0_nbr), t(edge), t(mask)).numpy()

    def stage_c(self, m1_own, m1_nbr, edge, mask, h):
        t = self.torch.from_numpy
        with self.torch.no_grad():
            mu, h2 = self.actor.stage_c(t(m1_own), t(m1_nbr), t(edge), t(mask), t(h))
            return self.torch.tanh(mu).numpy(), h2.numpy()


def open_engine(backend: str, model: Path, board_id: int, layer_timeout_ms: int) -> Board:
    """An engine of `backend` on `model`: an export folder (native, onnx), or a checkpoint .pt or an
    export folder whose manifest names it (torch)."""
    model = Path(model)
    if backend == "native":
        manifest.read(model)
        return Board(board_lib.native_lib(model), board_id, layer_timeout_ms)
    if backend == "onnx":
        stages = _OnnxStages(model)
    elif backend == "torch":
        stages = _TorchStages(model)
    else:
        raise EngineInputError(f"backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    return CallbackBoard(board_lib.callback_lib(*stages.lib_args), stages, board_id, layer_timeout_ms)
