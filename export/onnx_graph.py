"""The per-board step as ONNX: one graph per exchange stage (policy_a/b/c.onnx).

One graph per stage, in its own file, because a board runs the stages at different moments (a
radio exchange between them) and onnxruntime requires every input of a graph to be fed: a single
graph with all three stages would make a runtime invent the inputs of the stages it is not
running.  Inputs have a free leading batch axis B (1 on a board; verify feeds many boards at
once), neighbour inputs are padded to K_MAX with a boolean mask:

  policy_a.onnx  node (B, NODE_DIM)                                        -> m0 (B, H)
  policy_b.onnx  m0_own (B, H), m0_nbr (B, K, H), edge (B, K, E), mask (B, K) -> m1 (B, H)
  policy_c.onnx  m1_own, m1_nbr, edge, mask, h (B, H)                      -> action (B, 2), h_out (B, H)

The graphs are built node by node with onnx.helper from the float32 weights of the checkpoint
(whatever the C scheme): ONNX is the float reference any runtime can run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from swarmform.spec.features import EDGE_DIM, K_MAX, NODE_DIM
from swarmform.toolchain.onnx_stages import STAGES
from swarmform.trainer.actor import ATTENTION_SLOPE, Actor

OPSET = 17
IR_VERSION = 8  # onnxruntime >= 1.14 reads it
STAGE_FILES = {s: st.file for s, st in STAGES.items()}  # toolchain/onnx_stages.py: names and I/O


class _Graph:
    def __init__(self, sd: dict[str, np.ndarray]):
        self.sd, self.nodes, self.inits, self._n = sd, [], [], 0

    def const(self, name: str, value: np.ndarray) -> str:
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(value), name))
        return name

    def op(self, kind: str, inputs: list[str], out: str | None = None, **attrs) -> str:
        self._n += 1
        out = out or f"{kind.lower()}_{self._n}"
        self.nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def linear(self, x: str, prefix: str, bias: bool = True, out: str | None = None) -> str:
        w = self.const(f"{prefix}.weight.T", self.sd[f"{prefix}.weight"].T.copy())
        if not bias:
            return self.op("MatMul", [x, w], out)
        y = self.op("MatMul", [x, w])
        return self.op("Add", [y, self.const(f"{prefix}.bias", self.sd[f"{prefix}.bias"])], out)

    def gat_receive(self, layer: str, m_own: str, m_nbr: str, edge: str, mask: str) -> str:
        """EdgeGAT.receive, folded as the C does it (nn.h): u_a = U^T a_edge scores the edges and
        U is applied once, to the attention-weighted mean edge."""
        col = lambda name, v: self.const(f"{layer}.{name}", v.reshape(-1, 1).astype(np.float32))  # noqa: E731
        ax2 = self.const(f"{layer}.axes2", np.array([2], np.int64))
        ax1 = self.const(f"{layer}.axes1", np.array([1], np.int64))
        u = self.sd[f"{layer}.u.weight"].astype(np.float64)
        u_a = u.T @ self.sd[f"{layer}.a_edge"].astype(np.float64)  # (E,)
        s_dst = self.op("MatMul", [m_own, col("a_dst", self.sd[f"{layer}.a_dst"])])  # (B, 1)
        s_src = self.op("Squeeze", [self.op("MatMul", [m_nbr, col("a_src", self.sd[f"{layer}.a_src"])]), ax2])
        s_edge = self.op("Squeeze", [self.op("MatMul", [edge, col("u_a", u_a)]), ax2])  # (B, K)
        s_sum = self.op("Add", [self.op("Add", [s_dst, s_src]), s_edge])
        score = self.op("LeakyRelu", [s_sum], alpha=ATTENTION_SLOPE)
        masked = self.op("Where", [mask, score, self.const(f"{layer}.neg", np.array(-1e30, np.float32))])
        alpha = self.op("Unsqueeze", [self.op("Mul", [self.op("Softmax", [masked], axis=-1),
                                                      self.op("Cast", [mask], to=TensorProto.FLOAT)]), ax1])
        m_agg = self.op("Squeeze", [self.op("MatMul", [alpha, m_nbr]), ax1])  # (B, H); alone: 0
        ebar = self.op("Squeeze", [self.op("MatMul", [alpha, edge]), ax1])  # (B, E)
        q = self.linear(ebar, f"{layer}.u", bias=False)  # (B, H)
        return self.op("Elu", [self.op("Add", [self.op("Add", [m_own, m_agg]), q])], alpha=1.0)

    def model(self, name: str, inputs, outputs, meta: dict[str, str]) -> onnx.ModelProto:
        g = helper.make_graph(self.nodes, name, inputs, outputs, initializer=self.inits)
        m = helper.make_model(g, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="swarmform export")
        m.ir_version = IR_VERSION
        helper.set_model_props(m, meta)
        onnx.checker.check_model(m, full_check=True)
        return m


def _vi(name: str, dims: list, dtype=TensorProto.FLOAT):
    return helper.make_tensor_value_info(name, dtype, dims)


def build(actor: Actor, meta: dict[str, str]) -> dict[str, onnx.ModelProto]:
    sd = {k: v.detach().float().numpy() for k, v in actor.state_dict().items()}
    hid = actor.hidden
    B, K = "B", K_MAX
    nbr = lambda n: _vi(n, [B, K, hid])  # noqa: E731
    edge, mask = _vi("edge", [B, K, EDGE_DIM]), _vi("mask", [B, K], TensorProto.BOOL)
    out = {}

    g = _Graph(sd)
    h = g.op("Elu", [g.linear("node", "enc1")], alpha=1.0)
    h = g.op("Elu", [g.linear(h, "enc2")], alpha=1.0)
    g.linear(h, "gat1.w", out="m0")
    out["a"] = g.model("policy_stage_a", [_vi("node", [B, NODE_DIM])], [_vi("m0", [B, hid])],
                       {**meta, "stage": "a"})

    g = _Graph(sd)
    h = g.gat_receive("gat1", "m0_own", "m0_nbr", "edge", "mask")
    g.linear(h, "gat2.w", out="m1")
    out["b"] = g.model("policy_stage_b", [_vi("m0_own", [B, hid]), nbr("m0_nbr"), edge, mask],
                       [_vi("m1", [B, hid])], {**meta, "stage": "b"})

    g = _Graph(sd)
    x = g.gat_receive("gat2", "m1_own", "m1_nbr", "edge", "mask")
    gi = g.op("Add", [g.op("MatMul", [x, g.const("gru.w_ih.T", sd["gru.weight_ih"].T.copy())]),
                      g.const("gru.b_ih", sd["gru.bias_ih"])])
    gh = g.op("Add", [g.op("MatMul", ["h", g.const("gru.w_hh.T", sd["gru.weight_hh"].T.copy())]),
                      g.const("gru.b_hh", sd["gru.bias_hh"])])
    split = g.const("gru.split", np.array([hid, hid, hid], np.int64))
    ir, iz, i_n = "gi_r", "gi_z", "gi_n"
    hr, hz, hn = "gh_r", "gh_z", "gh_n"
    g.nodes.append(helper.make_node("Split", [gi, split], [ir, iz, i_n], axis=-1))
    g.nodes.append(helper.make_node("Split", [gh, split], [hr, hz, hn], axis=-1))
    r = g.op("Sigmoid", [g.op("Add", [ir, hr])])
    z = g.op("Sigmoid", [g.op("Add", [iz, hz])])
    n = g.op("Tanh", [g.op("Add", [i_n, g.op("Mul", [r, hn])])])
    one = g.const("one", np.array(1.0, np.float32))
    g.op("Add", [g.op("Mul", [g.op("Sub", [one, z]), n]), g.op("Mul", [z, "h"])], out="h_out")
    g.op("Tanh", [g.linear("h_out", "head")], out="action")
    out["c"] = g.model("policy_stage_c", [_vi("m1_own", [B, hid]), nbr("m1_nbr"), edge, mask,
                                          _vi("h", [B, hid])],
                       [_vi("action", [B, 2]), _vi("h_out", [B, hid])], {**meta, "stage": "c"})
    return out


def save(models: dict[str, onnx.ModelProto], folder: Path) -> dict[str, Path]:
    paths = {}
    for stage, m in models.items():
        paths[stage] = folder / STAGE_FILES[stage]
        onnx.save(m, paths[stage])
    return paths
