"""What a model costs on a board: weight bytes, working RAM, MACs per tick, budgets, object sizes.

Budgets (datasheet SRAM / the usual module flash):
  RP2040 264 KB RAM / 2 MB flash (Cortex-M0+, no FPU)     RP2350 520 KB / 4 MB (Cortex-M33, FPU)
  ESP32  520 KB / 4 MB (Xtensa LX6, FPU)                   ESP32-C3 400 KB / 4 MB (RISC-V rv32imc, no FPU)
The policy may take at most half the flash and a quarter of the RAM: the rest belongs to the
firmware (radio stack, ESP-IDF or the Pico SDK, the protocol buffers).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from swarmform.spec.features import EDGE_DIM, K_MAX, NODE_DIM
from swarmform.toolchain.targets import KB, TARGETS

from .errors import BudgetError

FLASH_SHARE, RAM_SHARE = 0.5, 0.25


def macs_per_tick(hidden: int, k: int = K_MAX, node_dim: int = NODE_DIM, edge_dim: int = EDGE_DIM) -> int:
    """Multiply-accumulates of one board's tick with k neighbours, counted from the C loops.

    (trainer.actor.Actor.macs leaves out the attention-weighted sum, k x hidden per layer, and the
    GRU's two elementwise products.)
    """
    h = hidden
    encode = node_dim * h + h * h
    message = h * h  # each of the two layers, on the sender
    # own score; U ebar once; per edge a_src.m, u_a.e and the attention-weighted sums of m and e
    # (the folded form of nn.h: before the fold, U e ran once per edge, k x edge_dim x h)
    receive = h + edge_dim * h + k * (2 * h + 2 * edge_dim)
    gru = 6 * h * h + 2 * h
    return encode + 2 * message + 2 * receive + gru + 2 * h


def weight_bytes(hidden: int, scheme: str, node_dim: int = NODE_DIM, edge_dim: int = EDGE_DIM) -> int:
    """Bytes of the const arrays of one scheme (equals QuantModel.weight_bytes; known before any
    calibration, so a model too large is refused at once)."""
    h = hidden
    rows = [(h, node_dim, True), (h, h, True), (h, h, True), (h, edge_dim, False), (h, h, True),
            (h, edge_dim, False), (3 * h, h, True), (3 * h, h, True), (2, h, True)]
    total = 0
    for out, inp, bias in rows:
        if scheme == "f32":
            total += 4 * out * inp + (4 * out if bias else 0)
        elif scheme == "w8a32":
            total += out * inp + 4 * out + (4 * out if bias else 0)
        else:
            total += out * inp + 4 * out + out + (4 * out if bias else 0)  # w, mult, shift, bias
    rows_a = 2 * h + edge_dim  # a_dst, a_src and the folded u_a = U^T a_edge
    per_attention = {"f32": 4 * rows_a, "w8a32": rows_a + 3 * 4, "int8": rows_a + 3 * 4 + 3}[scheme]
    return total + 2 * per_attention


def working_ram(hidden: int, scheme: str, k: int = K_MAX, node_dim: int = NODE_DIM,
                edge_dim: int = EDGE_DIM) -> int:
    """Bytes a board holds for one tick: inputs, neighbour messages, state, and policy_work_t."""
    e = 2 if scheme == "int8" else 4  # features, messages, state, action
    acc = 4  # accumulators, and the int8 scheme's int32 edge features (policy_edge_t)
    # node, edges, own m0 and m1, neighbours' m0 and m1, GRU state, action; the mask bytes
    io = e * (node_dim + 2 * hidden + 2 * k * hidden + hidden + 2) + acc * k * edge_dim + k
    work = e * 2 * hidden + acc * (edge_dim + k + hidden)  # policy_work_t (ebar: the weighted mean edge)
    return io + work


def check_budget(target: str, hidden: int, scheme: str) -> dict:
    t = TARGETS[target]
    wb, ram = weight_bytes(hidden, scheme), working_ram(hidden, scheme)
    out = {"target": target, "weight_bytes": wb, "working_ram_bytes": ram}
    if t.flash == 0:
        return out  # the host has no budget
    flash_cap, ram_cap = int(t.flash * FLASH_SHARE), int(t.ram * RAM_SHARE)
    out.update(flash_budget=flash_cap, ram_budget=ram_cap)
    if wb > flash_cap:
        raise BudgetError(f"model too large for {target}: {scheme} weights take {wb / KB:.1f} KB of "
                          f"flash, the policy's budget is {flash_cap / KB:.0f} KB (half of "
                          f"{t.flash / KB:.0f} KB); try --quant int8 or a smaller model")
    if ram > ram_cap:
        raise BudgetError(f"model too large for {target}: a tick needs {ram / KB:.1f} KB of RAM, the "
                          f"policy's budget is {ram_cap / KB:.0f} KB (a quarter of {t.ram / KB:.0f} KB)")
    return out


# ---- object sizes -------------------------------------------------------------------------------
NN_FILES = {"f32": ("dense_f32", "gat_f32", "gru_f32", "act_f32"),
            "w8a32": ("dense_w8a32", "gat_w8a32", "gru_w8a32", "act_f32"),
            "int8": ("dense_int8", "gat_int8", "gru_int8", "act_int8")}


def compiler_for(target: str) -> tuple[str, str, bool]:
    """(compiler, size tool, cross?) for a target: its cross compiler when installed, else gcc."""
    t = TARGETS[target]
    if t.cc and shutil.which(t.cc) and shutil.which(t.size_tool):
        return t.cc, t.size_tool, True
    return os.environ.get("CC", "gcc"), "size", False


def _sections(size_tool: str, obj: Path) -> dict[str, int]:
    res = subprocess.run([size_tool, "-A", str(obj)], capture_output=True, text=True, check=True)
    out: dict[str, int] = {}
    for line in res.stdout.splitlines():
        m = re.match(r"^(\.\S+)\s+(\d+)\s+\d+", line)
        if m:
            out[m.group(1)] = int(m.group(2))
    return out


def _kind(section: str) -> str | None:
    # .data.rel.ro: const data holding addresses (policy.c's layer tables) in a position-independent
    # host build; on a board it is flash like .rodata
    for prefix, kind in ((".data.rel.ro", "rodata"), (".text", "text"), (".literal", "text"),
                         (".rodata", "rodata"), (".srodata", "rodata"), (".data", "data"), (".sdata", "data"),
                         (".bss", "bss"), (".sbss", "bss")):
        if section.startswith(prefix):
            return kind
    return None


def object_sizes(export_dir: Path, scheme: str, target: str) -> dict:
    """Compile the policy for `target` (its cross compiler if installed, else the host's gcc)
    and measure: code (text + the kernels' own const tables), weights (policy_model.o const
    data), static RAM (data + bss of everything)."""
    from swarmform.toolchain.host import CORE, STRICT

    cc, size_tool, cross = compiler_for(target)
    flags = [*STRICT, *(TARGETS[target].flags if cross else ("-Os",)), "-ffunction-sections",
             "-fdata-sections", f"-I{CORE}", f"-I{export_dir}"]
    sources = {"policy": CORE / "policy.c", "policy_model": Path(export_dir) / "policy_model.c"}
    sources.update({n: CORE / "nn" / f"{n}.c" for n in NN_FILES[scheme]})
    totals = {"code": 0, "weights": 0, "static_ram": 0}
    with tempfile.TemporaryDirectory() as tmp:
        for name, src in sources.items():
            obj = Path(tmp) / f"{name}.o"
            subprocess.run([cc, *flags, "-c", str(src), "-o", str(obj)], check=True, capture_output=True)
            for sec, n in _sections(size_tool, obj).items():
                kind = _kind(sec)
                if kind in ("data", "bss"):
                    totals["static_ram"] += n
                elif kind == "rodata" and name == "policy_model":
                    totals["weights"] += n
                elif kind in ("text", "rodata"):
                    totals["code"] += n
    totals.update(compiler=Path(cc).name, cross=cross)
    return totals
