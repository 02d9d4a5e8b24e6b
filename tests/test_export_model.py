"""`swarmform export` / `verify` end to end on a small model made here (no runs/ needed):
artefacts, the contract in the header, strict compilation, ONNX, per-tick parity, the C policy in
closed loop, verify's bounds, and every refusal."""

from __future__ import annotations

import json
import platform
import re
import subprocess

import numpy as np
import pytest
import torch

from swarmform.cli import main
from swarmform.export import footprint
from swarmform.export.quantize import quantize
from swarmform.export.reference import reference_for
from swarmform.export.rollout import reference_step, rollouts, trace
from swarmform.hil_sim.templates import builtin, resolve
from swarmform.spec import features
from swarmform.trainer.actor import Actor
from swarmform.trainer.checkpoint import save_model, weights_hash

SHAPES = ["triangular", "hexagonal", "circular", "rectangular"]
VALID = {"succ@0.4d": 0.0, "succ@0.25d": 0.0, "agent_match": 0.0, "match_d": 1.0, "coll_per_n": 0.0}


def _actor(seed: int, hidden: int = 32) -> Actor:
    torch.manual_seed(seed)
    a = Actor(hidden=hidden)
    with torch.no_grad():
        for p in a.parameters():
            p.normal_(0.0, 0.3)
    return a


def _save(path, actor, **meta):
    save_model(path, actor, **{"n_train": 10, "shapes": SHAPES, "teacher": "weighted", "stage": "bc",
                               "iteration": 0, "valid": VALID, **meta})
    return path


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    torch.set_num_threads(1)  # see export.commands._one_thread
    d = tmp_path_factory.mktemp("model")
    actor = _actor(0)
    return _save(d / "model.pt", actor), actor


@pytest.fixture(scope="module")
def exports(model, tmp_path_factory):
    path, _ = model
    root = tmp_path_factory.mktemp("exports")
    out = {}
    for scheme in ("f32", "w8a32", "int8"):
        out[scheme] = root / scheme
        assert main(["export", "--model", str(path), "--quant", scheme, "--out", str(out[scheme]),
                     "--target", "rp2040" if scheme == "int8" else "esp32", "--calib", "1"]) == 0
    return out


@pytest.fixture(scope="module")
def batches(model):
    _, actor = model
    return list(rollouts(actor, 10, resolve("all", 10), 4, 5_000_000, 300, every=50))


def _gcc():
    from tools import require

    return require("gcc")


# ---- artefacts ------------------------------------------------------------------------------------
def test_export_writes_every_artefact(model, exports):
    _, actor = model
    for scheme, d in exports.items():
        for f in ("policy_model.h", "policy_model.c", "manifest.json", "model.pt", "policy_a.onnx",
                  "policy_b.onnx", "policy_c.onnx"):
            assert (d / f).is_file(), (scheme, f)
        man = json.loads((d / "manifest.json").read_text())
        assert man["scheme"] == scheme and man["model"]["hash"] == weights_hash(actor)
        assert man["model"]["contract_version"] == features.CONTRACT_VERSION
        assert man["macs_per_tick"] == footprint.macs_per_tick(actor.hidden)
        assert man["dims"]["k_max"] == features.K_MAX
        assert man["sizes"]["weight_bytes"] == sum(a["bytes"] for a in man["arrays"].values())
        assert man["messages"]["m0"]["bytes"] == 32 * (2 if scheme == "int8" else 4)
    man = json.loads((exports["int8"] / "manifest.json").read_text())
    assert man["quant"]["calib"]["episodes"] == 1 and set(man["quant"]["ranges"]) >= {"node", "mu"}
    assert man["sizes"]["flash_budget"] == 1024 * 1024  # rp2040: half of 2 MB


def _defines(text: str) -> dict[str, str]:
    return dict(re.findall(r"^#define (\w+) (.+)$", text, re.M))


def test_header_carries_the_contract_and_identity(model, exports):
    _, actor = model
    d = _defines("".join((exports["int8"] / f).read_text() for f in ("policy_model.h", "policy_contract.h")))
    assert d["POLICY_MODEL_HASH"] == f'"{weights_hash(actor)}"'
    assert d["POLICY_CONTRACT_VERSION"] == str(features.CONTRACT_VERSION)
    assert d["POLICY_K_MAX"] == "16" and d["POLICY_NODE_DIM"] == str(features.NODE_DIM)
    assert d["POLICY_SCHEME"] == "POLICY_SCHEME_INT8" and d["POLICY_ACT_BITS"] == "16"
    for prefix, table in (("NODE", features.NODE_FEATURES), ("EDGE", features.EDGE_FEATURES)):
        for name, off, size, scale, _ in features.table_rows(table):
            key = f"POLICY_{prefix}_{name.upper()}"
            assert int(d[f"{key}_OFFSET"]) == off and int(d[f"{key}_SIZE"]) == size
            assert float(d[f"{key}_SCALE"].rstrip("f")) == pytest.approx(scale, rel=1e-7)
    src = (exports["int8"] / "policy_model.c").read_text()
    scales = re.search(r"policy_node_scale\[\d+\] = \{([^}]*)\}", src).group(1)
    vals = [float(v.rstrip("f")) for v in scales.replace("\n", " ").split(",") if v.strip()]
    want = [f.scale for f in features.NODE_FEATURES for _ in range(f.size)]
    assert vals == pytest.approx(want, rel=1e-7)


def test_export_is_deterministic(model, exports, tmp_path):
    path, _ = model
    assert main(["export", "--model", str(path), "--quant", "int8", "--out", str(tmp_path / "again"),
                 "--target", "rp2040", "--calib", "1"]) == 0
    for f in ("policy_model.h", "policy_model.c"):
        assert (tmp_path / "again" / f).read_bytes() == (exports["int8"] / f).read_bytes()


# ---- the C compiles cleanly -------------------------------------------------------------------------
@pytest.mark.toolchain
@pytest.mark.parametrize("scheme", ["f32", "w8a32", "int8"])
def test_generated_and_core_c_compile_strict(exports, scheme, tmp_path):
    from swarmform.toolchain.host import CORE, STRICT, nn_sources

    cc = _gcc()
    d = exports[scheme]
    srcs = [d / "policy_model.c", CORE / "policy.c", *nn_sources()]
    for src in srcs:
        res = subprocess.run([cc, *STRICT, "-O2", f"-I{CORE}", f"-I{d}", "-c", str(src), "-o",
                              str(tmp_path / (src.stem + ".o"))], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
    # the header alone, included by a C99 translation unit that uses it
    probe = tmp_path / "probe.c"
    probe.write_text('#include "policy.h"\n'
                     "int probe(void) { return POLICY_K_MAX + (int)sizeof(policy_work_t); }\n")
    res = subprocess.run([cc, *STRICT, f"-I{CORE}", f"-I{d}", "-c", str(probe), "-o",
                          str(tmp_path / "probe.o")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


@pytest.mark.toolchain
@pytest.mark.parametrize("target,scheme,compiler", [
    ("rp2040", "int8", "arm-none-eabi-gcc"), ("rp2350", "f32", "arm-none-eabi-gcc"),
    ("esp32c3", "int8", "riscv64-unknown-elf-gcc"), ("esp32c3", "w8a32", "riscv64-unknown-elf-gcc")])
def test_cross_compiles_strict_for_the_boards(exports, target, scheme, compiler):
    """The core and the generated model build -Werror -pedantic with each board's cross compiler,
    and the footprint is measured from those objects (not the host stand-in)."""
    from tools import require

    from swarmform.export import footprint

    require(compiler)
    sizes = footprint.object_sizes(exports[scheme], scheme, target)
    assert sizes["weights"] > 10_000  # the const arrays went into the object
    assert 0 < sizes["code"] < 64 * 1024
    assert sizes["static_ram"] == 0  # every buffer is the caller's


@pytest.mark.toolchain
def test_int8_path_uses_no_float(exports, tmp_path):
    """Cores without an FPU: the int8 kernels and stages compile with float registers disabled."""
    from swarmform.toolchain.host import CORE, STRICT

    cc = _gcc()
    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("-mgeneral-regs-only is checked on x86-64")
    d = exports["int8"]
    for src in (CORE / "policy.c", *(CORE / "nn" / f"{n}.c" for n in
                                     ("dense_int8", "gat_int8", "gru_int8", "act_int8"))):
        res = subprocess.run([cc, *STRICT, "-O2", "-mgeneral-regs-only", f"-I{CORE}", f"-I{d}", "-c",
                              str(src), "-o", str(tmp_path / "x.o")], capture_output=True, text=True)
        assert res.returncode == 0, (src.name, res.stderr)
    # and the check can fail: a float kernel does not compile that way
    res = subprocess.run([cc, *STRICT, "-O2", "-mgeneral-regs-only", f"-I{CORE}", "-c",
                          str(CORE / "nn" / "act_f32.c"), "-o", str(tmp_path / "y.o")],
                         capture_output=True, text=True)
    assert res.returncode != 0


# ---- numbers ----------------------------------------------------------------------------------------
def test_trace_is_the_actor(model, batches):
    _, actor = model
    for b in batches[:3]:
        _, got = trace(actor, b)
        want = reference_step(actor, b)
        for k in ("m0", "m1", "action", "h_out"):
            torch.testing.assert_close(getattr(got, k), getattr(want, k), rtol=1e-5, atol=1e-6)


def test_onnx_loads_and_matches_torch(model, exports, batches):
    _, actor = model
    from swarmform.toolchain import manifest
    from swarmform.toolchain.onnx_stages import OnnxStages

    ort = OnnxStages(manifest.read(exports["f32"]), check=True)  # onnx.checker runs on load
    worst = 0.0
    for b in batches:
        r = reference_step(actor, b)
        m0 = ort.stage_a(b.node.numpy())
        m1 = ort.stage_b(r.m0.numpy(), b.gather(r.m0).numpy(), b.edge.numpy(), b.mask.numpy())
        act, h = ort.stage_c(r.m1.numpy(), b.gather(r.m1).numpy(), b.edge.numpy(), b.mask.numpy(),
                             b.h.numpy())
        for got, want in ((m0, r.m0), (m1, r.m1), (act, r.action), (h, r.h_out)):
            worst = max(worst, float(np.abs(got - want.numpy()).max()))
    assert worst <= 1e-5
    # the graphs take any batch, including one board
    b = batches[0]
    one = ort.stage_a(b.node[:1].numpy())
    assert one.shape == (1, 32)


@pytest.mark.toolchain
def test_end_to_end_step_parity_every_scheme(model, exports, batches):
    from swarmform.export.verify import c_tick, ref_tick
    from swarmform.toolchain.host import PolicyLib

    _gcc()
    _, actor = model
    for scheme, d in exports.items():
        lib = PolicyLib(d)
        assert lib.scheme == scheme and lib.model_hash == weights_hash(actor)
        man = json.loads((d / "manifest.json").read_text())
        qm = quantize(actor, scheme, man["quant"].get("ranges"))
        ref = reference_for(qm)
        fracs = qm.fracs if scheme == "int8" else None
        errs = []
        for b in batches:
            want = reference_step(actor, b).action.numpy()
            h = b.h.numpy()
            if scheme == "int8":
                h = ref.quantize_state(h).astype(np.int16)
            act, _ = c_tick(lib, fracs, b, h)
            errs.append(np.abs(act - want))
            ract, _ = ref_tick(ref, fracs, b, h.astype(np.int64 if scheme == "int8" else np.float64))
            if scheme == "int8":
                assert np.array_equal(np.rint(act * 32768).astype(np.int64), ract)  # bit for bit
            else:
                np.testing.assert_allclose(act, ract, atol=1e-5)
        err = np.concatenate(errs)
        if scheme == "f32":
            assert err.max() <= 1e-4
        else:  # quantization error of a random (sharp) net: small against |a| <= 1 on average
            assert err.mean() < 0.02 and err.max() < 0.3, (scheme, err.mean(), err.max())


@pytest.mark.toolchain
def test_c_policy_acts_like_torch_along_a_trajectory(model, exports):
    """The C policy behind the benchmark interface (features from swarmform.trainer.observe, the three stages
    per robot, its own GRU state carried between ticks), on the trajectory torch drives.  (Driving
    two worlds apart would compare chaos: contacts amplify 1e-7 differences within tens of steps.)"""
    from swarmform.export.verify import CPolicy
    from swarmform.hil_sim.world import World
    from swarmform.toolchain.host import PolicyLib
    from swarmform.trainer.policy import ActorPolicy

    _gcc()
    _, actor = model
    w = World(10)
    w.reset(builtin("hexagonal", 10), seed=0, episodes=2)
    torch_pol, c_pol = ActorPolicy(actor), CPolicy(PolicyLib(exports["f32"]))
    torch_pol.reset(w)
    c_pol.reset(w)
    worst = 0.0
    with torch.no_grad():
        for _ in range(40):
            a_c = c_pol.act(w)
            a_t = torch_pol.act(w)
            worst = max(worst, float((a_c - a_t).abs().max()))
            w.step(a_t)
    assert worst <= 1e-4
    assert float(w.vel.abs().max()) > 0  # the robots did move


# ---- verify --------------------------------------------------------------------------------------------
@pytest.mark.toolchain
def test_verify_passes_and_reports(exports, tmp_path, capsys):
    _gcc()
    js = tmp_path / "report.json"
    rc = main(["verify", str(exports["int8"]), "--seeds", "1", "--episodes", "2", "--horizon", "20",
               "--parity-episodes", "1", "--json", str(js)])
    out = capsys.readouterr().out
    assert rc == 0, out
    doc = json.loads(js.read_text())
    assert doc["ok"] and doc["parity"]["c_vs_reference"] == 0
    assert "onnxruntime vs torch" in out and "closed loop" in out and "C int8" in out


@pytest.mark.toolchain
def test_verify_fails_on_a_tampered_export(exports, tmp_path, capsys):
    import shutil

    _gcc()
    bad = tmp_path / "bad"
    shutil.copytree(exports["f32"], bad)
    src = (bad / "policy_model.c").read_text()
    head, rest = src.split("const float policy_head_b[2] = {", 1)
    values_line_dropped = rest.split("\n", 2)[2]  # "{" then one line of values then "};"
    (bad / "policy_model.c").write_text(head + "const float policy_head_b[2] = {\n    0.5f, -0.5f,\n"
                                        + values_line_dropped)
    rc = main(["verify", str(bad), "--skip-closed-loop", "--parity-episodes", "1"])
    out = capsys.readouterr().out
    assert rc == 1 and "FAIL" in out and "BOUND BROKEN" in out


# ---- refusals -------------------------------------------------------------------------------------------
def _export(path, out, *extra):
    return main(["export", "--model", str(path), "--quant", "f32", "--out", str(out), *extra])


@pytest.mark.parametrize("field,value", [("contract_version", 99), ("arch", "mlp-v0")])
def test_export_refuses_another_contract_or_architecture(tmp_path, capsys, field, value):
    path = _save(tmp_path / "m.pt", _actor(1), **{field: value})
    assert _export(path, tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert f"field {field!r} is {value!r}" in err


def test_export_refuses_nan_weights(tmp_path, capsys):
    a = _actor(2)
    with torch.no_grad():
        a.gat2.u.weight[3, 4] = float("nan")
    path = _save(tmp_path / "m.pt", a)
    assert _export(path, tmp_path / "out") == 2
    assert "'gat2.u.weight' holds NaN or Inf" in capsys.readouterr().err


def test_export_refuses_a_model_too_large_for_the_target(tmp_path, capsys):
    path = _save(tmp_path / "big.pt", Actor(hidden=256))
    assert main(["export", "--model", str(path), "--quant", "f32", "--out", str(tmp_path / "o"),
                 "--target", "rp2040"]) == 2
    assert "model too large for rp2040" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_export_refuses_a_folder_holding_another_model(model, tmp_path, capsys):
    path, _ = model
    other = _save(tmp_path / "other.pt", _actor(5))
    out = tmp_path / "out"
    assert _export(path, out) == 0
    assert _export(path, out) == 0  # the same model again is fine
    assert _export(other, out) == 2
    assert "already holds the export of another model" in capsys.readouterr().err
    assert _export(other, out, "--force") == 0
    assert json.loads((out / "manifest.json").read_text())["model"]["hash"] == weights_hash(_actor(5))


def test_verify_refuses_a_folder_that_is_not_an_export(tmp_path, capsys):
    assert main(["verify", str(tmp_path)]) == 2
    assert "manifest.json: no such file" in capsys.readouterr().err


def test_shipped_n10_int8_export_error_is_at_tflm_level(n10_export):
    """The shipped n10 is on the int8 weight grid (swarmform quant-aware), so its int8 export's action
    error is activation rounding only: at most 0.03 max and 0.003 mean on held-out board-ticks (what
    TFLM's int16-activation kernels reach on a network of this structure; bench/tflm.py on these
    very weights gives about 0.3 max).  Four held-out episodes, no closed loop."""
    from swarmform.export.verify import verify

    rep = verify(n10_export("int8"), parity_episodes=4, closed_loop=False, progress=False)
    err = rep.doc["c_vs_torch"]
    assert err["max"] <= 0.03 and err["mean"] <= 0.003, err
    assert rep.doc["by_stage"]["weights alone (w8a32), whole tick"]["max"] <= 1e-4  # on the grid
