"""Instructions of one control tick on each board, counted by emulating the cross-built code.

For each target and scheme the policy (firmware/core/policy.c + nn/ + the generated
policy_model.c) and bench/firmware_tick.c are cross-compiled with the target's flags
(export/footprint.py TARGETS) and linked bare-metal with bench/firmware_tick.ld; unicorn loads the
ELF's segments, and the three stage entry points (policy_stage_a, _b, _c via the harness) run
with a code hook counting every instruction executed.  Cortex-M0+ (RP2040) and Cortex-M33
(RP2350, hard float) in Thumb mode, the ESP32-C3 as rv32imc.

Estimated time = instructions / clock (RP2040 133 MHz, RP2350 150 MHz, ESP32-C3 160 MHz), i.e.
assuming about one instruction per cycle: flash wait states, the M0+'s 2-cycle loads/branches and
the C3's multi-cycle divide make it a lower bound of the order, not a cycle count.  The M0+ and
rv32imc have no FPU: every float add/multiply of f32/w8a32 is a soft-float library call of tens
of instructions, which is why RP2040 runs int8.  MACs: export/footprint.py macs_per_tick, the
1-MAC-per-cycle floor.  Flash: the linked image's text + rodata + data (only what a tick
reaches, --gc-sections); static RAM: its data + bss, which here includes the tick's I/O
buffers and policy_work_t (the harness holds them statically).

    python bench/firmware.py [--model models/n10.pt] [--calib 4] [--json FILE] [--profile]

--profile adds, per run, the instructions attributed to each function symbol of the image
(the C functions that -Os did not inline, and libgcc helpers such as __muldi3).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from swarmform.export.footprint import macs_per_tick
from swarmform.models import DIR as MODELS
from swarmform.spec.build_cache import compile_cached
from swarmform.spec.errors import InputError
from swarmform.toolchain.host import CORE, STRICT, nn_sources
from swarmform.toolchain.targets import KB, TARGETS

REPO = Path(__file__).resolve().parent.parent
_BENCH = Path(__file__).resolve().parent

HARNESS = _BENCH / "firmware_tick.c"
LD = _BENCH / "firmware_tick.ld"
FLASH_BASE, FLASH_SIZE = 0x10000000, 4 << 20
RAM_BASE, RAM_SIZE = 0x20000000, 512 << 10
STOP = FLASH_BASE + FLASH_SIZE - 0x100  # return address: emulation ends when PC gets here
STACK_TOP = RAM_BASE + RAM_SIZE - 0x1000
TP_AREA = RAM_BASE + RAM_SIZE - 0x800  # thread pointer (picolibc's errno may be TLS)
CLOCK_MHZ = {"rp2040": 133, "rp2350": 150, "esp32c3": 160}
RUNS = (("rp2040", "int8"), ("rp2350", "f32"), ("rp2350", "w8a32"), ("esp32c3", "int8"),
        ("esp32c3", "w8a32"))
# RP2040 int8 bars at 8 neighbours: the policy stages a+b+c in 1 ms of rp2040js cycles at 133 MHz,
# the whole board tick (frames in, observation, policy, frames out) in 2 ms; flash and static RAM
# within the budget (issue 5) and no worse than before the compiler work of issue 13 (PREVIOUS)
K_CHECK, POLICY_CYCLES_MAX, TICK_MS_MAX, FLASH_MAX, RAM_MAX = 8, 133_000, 2.0, 128 * KB, 16 * KB
# bde0cb8, the same bench on n10 (contract v2, before the folded GAT and the M0+ kernels)
PREVIOUS = {"macs": 22_624, "stage_cycles": 345_908, "tick_cycles": 966_007, "instructions": 266_809,
            "flash": 20_120, "static_ram": 4_334}


def header_defines(policy: Path) -> dict[str, str]:
    """The POLICY_* macros of an export's two generated headers."""
    text = "".join((Path(policy) / h).read_text() for h in ("policy_contract.h", "policy_model.h"))
    return dict(re.findall(r"^#define (POLICY_\w+) (\S+)", text, flags=re.M))


def build_tick(target: str, policy: Path) -> Path:
    """The harness + policy linked bare-metal for `target` (cached like every export build)."""
    t = TARGETS[target]
    if t.cc is None:
        raise InputError(f"{target}: no cross compiler in export/footprint.py TARGETS")
    if shutil.which(t.cc) is None:
        raise InputError(f"{t.cc} not found on PATH: the {target} tick needs it")
    policy = Path(policy)
    src = [HARNESS, CORE / "policy.c", CORE / "safety.c", CORE / "obs.c", *nn_sources(),
           policy / "policy_model.c"]
    flags = [*STRICT, *t.flags, "-ffunction-sections", "-fdata-sections"]
    specs = ("--specs=nano.specs",) if t.cc.startswith("arm-") else ()
    link = (*specs, "-nostartfiles", f"-T{LD}", "-Wl,--gc-sections", "-Wl,-e,bench_stage_a",
            "-Wl,-u,bench_stage_b", "-Wl,-u,bench_stage_c", "-Wl,-u,bench_safety", "-lm", "-lc",
            "-lgcc")
    return compile_cached(t.cc, flags, src, [CORE, policy], f"tick-{target}.elf", link, (LD,))


class Emulated:
    """One linked tick image in unicorn: write inputs, call a stage, count its instructions."""

    def __init__(self, elf: Path, target: str):
        import unicorn as uc
        from elftools.elf.elffile import ELFFile

        self.uc_mod, self.target = uc, target
        with open(elf, "rb") as f:
            e = ELFFile(f)
            segs = [(s["p_vaddr"], s.data()) for s in e.iter_segments() if s["p_type"] == "PT_LOAD"]
            symtab = list(e.get_section_by_name(".symtab").iter_symbols())
            self.syms = {s.name: (s["st_value"], s["st_size"]) for s in symtab if s.name}
            # code symbols by start address (Thumb addresses have bit 0 set), for --profile
            self.funcs = sorted({(s["st_value"] & ~1, s["st_size"], s.name) for s in symtab
                                 if s.name and s["st_info"]["type"] == "STT_FUNC"})
            self.flash = self.ram = 0
            for sec in e.iter_sections():
                if not sec["sh_flags"] & 2 or sec["sh_size"] == 0:  # SHF_ALLOC
                    continue
                in_ram = RAM_BASE <= sec["sh_addr"] < RAM_BASE + RAM_SIZE
                if in_ram:
                    self.ram += sec["sh_size"]
                if not in_ram or sec["sh_type"] != "SHT_NOBITS":
                    self.flash += sec["sh_size"]
        self.riscv = target == "esp32c3"
        if self.riscv:
            from unicorn import riscv_const as rc

            self.mu = uc.Uc(uc.UC_ARCH_RISCV, uc.UC_MODE_RISCV32)
            self.r = rc
        else:
            from unicorn import arm_const as ac

            self.mu = uc.Uc(uc.UC_ARCH_ARM, uc.UC_MODE_THUMB | uc.UC_MODE_MCLASS)
            self.mu.ctl_set_cpu_model(ac.UC_CPU_ARM_CORTEX_M0 if target == "rp2040"
                                      else ac.UC_CPU_ARM_CORTEX_M33)
            self.r = ac
        self.mu.mem_map(FLASH_BASE, FLASH_SIZE)
        self.mu.mem_map(RAM_BASE, RAM_SIZE)
        for addr, data in segs:
            self.mu.mem_write(addr, data)
        self.count = 0
        self.by_addr: dict[int, int] | None = None  # set by profile(): instructions per address

        def hook(mu, addr, size, user):
            self.count += 1
            if self.by_addr is not None:
                self.by_addr[addr] = self.by_addr.get(addr, 0) + 1

        self.mu.hook_add(uc.UC_HOOK_CODE, hook)

    def profile(self) -> None:
        """From now on also count instructions per address (see per_function)."""
        self.by_addr = {}

    def per_function(self) -> dict[str, int]:
        """Instructions counted since profile(), attributed to the function symbol holding each
        address (library helpers such as __muldi3 or __aeabi_idiv included)."""
        import bisect

        starts = [f[0] for f in self.funcs]
        out: dict[str, int] = {}
        for addr, n in (self.by_addr or {}).items():
            i = bisect.bisect_right(starts, addr) - 1
            name = "?"
            if i >= 0:
                start, size, sym = self.funcs[i]
                name = sym if addr < start + max(size, 1) or size == 0 else "?"
            out[name] = out.get(name, 0) + n
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))

    def _addr(self, name: str) -> tuple[int, int]:
        if name not in self.syms:
            raise KeyError(f"{name} not in the tick image")
        return self.syms[name]

    def write(self, name: str, a: np.ndarray) -> None:
        addr, size = self._addr(name)
        data = np.ascontiguousarray(a).tobytes()
        assert len(data) == size, (name, len(data), size)
        self.mu.mem_write(addr, data)

    def read(self, name: str, dtype) -> np.ndarray:
        addr, size = self._addr(name)
        return np.frombuffer(bytes(self.mu.mem_read(addr, size)), dtype=dtype).copy()

    def call(self, name: str) -> int:
        """Run one argument-less function to its return; the instructions it executed."""
        entry = self._addr(name)[0]
        self.count = 0
        if self.riscv:
            r = self.r
            self.mu.reg_write(r.UC_RISCV_REG_SP, STACK_TOP)
            self.mu.reg_write(r.UC_RISCV_REG_RA, STOP)
            self.mu.reg_write(r.UC_RISCV_REG_TP, TP_AREA)
            if "__global_pointer$" in self.syms:
                self.mu.reg_write(r.UC_RISCV_REG_GP, self.syms["__global_pointer$"][0])
            self.mu.emu_start(entry, STOP)
        else:
            r = self.r
            self.mu.reg_write(r.UC_ARM_REG_SP, STACK_TOP)
            self.mu.reg_write(r.UC_ARM_REG_LR, STOP | 1)
            self.mu.emu_start(entry | 1, STOP)
        return self.count


def tick_inputs(defs: dict[str, str], k: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Random inputs of one tick with k neighbours present (values of order 1, in the scheme's
    element type and fixed-point format)."""
    rng = np.random.default_rng(seed)
    hid, node_dim, edge_dim = int(defs["POLICY_HIDDEN"]), int(defs["POLICY_NODE_DIM"]), int(
        defs["POLICY_EDGE_DIM"])
    k_max = int(defs["POLICY_K_MAX"])
    int8 = defs["POLICY_SCHEME_NAME"] == '"int8"'

    def val(n, q, dtype=np.int16):
        x = rng.uniform(-1.0, 1.0, n)
        return np.round(x * (1 << int(defs[q]))).astype(dtype) if int8 else x.astype(np.float32)

    mask = np.zeros(k_max, np.uint8)
    mask[:k] = 1
    return {"bench_node": val(node_dim, "POLICY_Q_NODE"),
            "bench_edge": val(k_max * edge_dim, "POLICY_Q_EDGE", np.int32), "bench_mask": mask,
            "bench_m0_nbr": val(k_max * hid, "POLICY_Q_MSG0"),
            "bench_m1_nbr": val(k_max * hid, "POLICY_Q_MSG1"),
            "bench_h": (np.round(rng.uniform(-0.5, 0.5, hid) * 32767).astype(np.int16) if int8
                        else rng.uniform(-0.5, 0.5, hid).astype(np.float32))}


def run_tick(target: str, policy: Path, k: int, seed: int = 0, profile: bool = False) -> dict:
    """Emulate one tick: instruction counts per stage, outputs, flash and static RAM (and with
    `profile`, "functions": instructions per function symbol)."""
    defs = header_defines(policy)
    emu = Emulated(build_tick(target, policy), target)
    inputs = tick_inputs(defs, k, seed)
    for name, a in inputs.items():
        emu.write(name, a)
    if profile:
        emu.profile()
    counts = [emu.call(f"bench_stage_{s}") for s in "abc"]
    dt = np.int16 if defs["POLICY_SCHEME_NAME"] == '"int8"' else np.float32
    outputs = {n: emu.read(f"bench_{n}", dt) for n in ("m0", "m1", "h", "action")}
    return {"target": target, "scheme": defs["POLICY_SCHEME_NAME"].strip('"'), "neighbours": k,
            "stages": counts, "instructions": sum(counts),
            "ms": sum(counts) / (CLOCK_MHZ[target] * 1e3),
            "macs": macs_per_tick(int(defs["POLICY_HIDDEN"]), k), "flash": emu.flash,
            "static_ram": emu.ram, "inputs": inputs, "outputs": outputs,
            **({"functions": emu.per_function()} if profile else {})}


def safety_scenes() -> dict[str, tuple[np.ndarray, list[float]]]:
    """SENSE lists for the safety layer (firmware/core/safety.c): (rel_pos of the neighbours, the
    command).  "clear": 16 neighbours out of reach, the command kept after one distance check each;
    "boxed": 6 neighbours at 33 mm all round (inside R) and a full-speed command, so every candidate
    with a lower cost than the best so far is checked against all 6 (the worst case)."""
    ring = lambda k, r, off: np.stack([r * np.cos(2 * np.pi * np.arange(k) / k + off),  # noqa: E731
                                       r * np.sin(2 * np.pi * np.arange(k) / k + off)], 1)
    return {"clear": (ring(16, 0.1, 0.1), [1.0, 0.2]), "boxed": (ring(6, 0.033, 0.05), [1.0, 0.3])}


def run_safety(target: str, policy: Path) -> dict[str, int]:
    """Instructions of one safety_filter call per scene of safety_scenes()."""
    emu = Emulated(build_tick(target, policy), target)
    out = {}
    nbr = np.dtype([("id", "u1"), ("rel_pos", "<f4", (2,)), ("rel_heading", "<f4")], align=True)  # obs_nbr_t
    for name, (rel, cmd) in safety_scenes().items():
        rec = np.zeros(emu.syms["bench_nbr"][1] // nbr.itemsize, dtype=nbr)
        rec["rel_pos"][:len(rel)] = rel
        emu.write("bench_nbr", rec)
        emu.write("bench_n_nbr", np.array([len(rel)], np.int32))
        emu.write("bench_cmd", np.array(cmd, np.float32))
        out[name] = emu.call("bench_safety")
    return out


# ---- rp2040js: cycles of the SDK image (issue 12) -------------------------------------------------
RP2040JS_KS = (2, 8, 16)
RP2040JS_TICKS = 3  # ticks per K; the last one is reported (the GRU state is no longer zero)
# 100 Mbaud: 0.1 us a byte, so the 1 + 2K frames that arrive during the tick add about 3 % at K = 8
# (their wire time; 921,600 baud would add 17 ms).  Not --baud 0 (no wire time): there, and from
# about 300 Mbaud, the emulated board of the interrupt-driven UART0 port stops answering, which is
# not understood yet (an rp2040js UART interrupt that is not raised again while bytes arrive faster
# than the handler drains them is the suspect).  The stage cycles are wire-free either way.
RP2040JS_BAUD = 100_000_000
RP2040JS_NOTE = (
    "rp2040js cycle model: 1 cycle per instruction plus its extras (loads/stores +1, APB +3/+4, SIO 0, "
    "taken branches, multi-cycle ops); instruction fetch is free wherever the code is: NOT modelled "
    "are the XIP cache (16 KB; misses cost a QSPI read of ~tens of cycles), flash wait states, bus "
    "contention (DMA, core 1) and the UART TX FIFO (writes take no time).  So flash and RAM images "
    "count alike here, and the figures are a lower bound for code in flash.")


def _scene(team: int, seed: int = 0):
    """`team` robots on a ring of 0.3 m (all within sensing range of each other): per robot the
    EPISODE and a tick's SENSE values (rel_pos in the body frame)."""
    rng = np.random.default_rng(seed)
    ang = np.linspace(0, 2 * np.pi, team, endpoint=False) + rng.uniform(-0.1, 0.1, team)
    pos = 0.3 * np.stack([np.cos(ang), np.sin(ang)], 1)
    th = rng.uniform(-np.pi, np.pi, team)
    vel = rng.normal(0, 0.1, (team, 2))
    z = rng.normal(0, 1, (team, 4))
    q = rng.uniform(-0.3, 0.3, (team, 2))  # each robot's starting slot's point

    def body(i, v):
        c, s_ = np.cos(th[i]), np.sin(th[i])
        return [float(c * v[0] + s_ * v[1]), float(-s_ * v[0] + c * v[1])]

    out = []
    for i in range(team):
        nbr = [{"id": j, "rel_pos": body(i, pos[j] - pos[i]), "rel_heading": float(th[j] - th[i])}
               for j in range(team) if j != i]
        out.append(({"team_size": team, "id": i, "z": z[i].tolist(), "q": q[i].tolist()},
                    {"vel_body": body(i, vel[i]), "nbr": nbr}))
    return out


def _symbols(elf: Path, names) -> dict[str, int]:
    from elftools.elf.elffile import ELFFile

    with open(elf, "rb") as f:
        syms = {s.name: s["st_value"] for s in ELFFile(f).get_section_by_name(".symtab").iter_symbols()}
    return {n: syms[n] for n in names}


def _exchange(natives, msgs: list[bytes]) -> list[list[bytes]]:
    """Every native board fed every other board's message: what each one sends back."""
    out = []
    for i, eng in enumerate(natives):
        got = []
        for j, w in enumerate(msgs):
            if j != i:
                got += eng.feed(w, 0)
        out.append(got)
    return out


def _function_ranges(elf: Path, out: Path) -> Path:
    """The ELF's function symbols as run_image.mjs --prof reads them: "start end name", sorted."""
    from elftools.elf.elffile import ELFFile

    with open(elf, "rb") as f:
        syms = {(s["st_value"] & ~1, s["st_size"], s.name) for s in ELFFile(f).get_section_by_name(".symtab")
                .iter_symbols() if s["st_info"]["type"] == "STT_FUNC" and s["st_size"] > 0}
    rows, end = [], -1
    for start, size, name in sorted(syms):
        if start >= end:  # aliases of one address: the first name
            rows.append(f"{start:x} {start + size:x} {name}")
            end = start + size
    out.write_text("\n".join(rows) + "\n")
    return out


def _prof(line: str) -> dict[str, int]:
    body = line.split(" ", 1)[1] if " " in line else ""
    return {k: int(float(v)) for k, v in (kv.split("=") for kv in body.split(",") if kv)}


def rp2040js_ticks(policy: Path, ks=RP2040JS_KS, copy_to_ram: bool = False, ticks: int = RP2040JS_TICKS,
                   baud: int | None = None, profile: bool = False):
    """The whole board tick of the SDK image in rp2040js cycles, K neighbours each: robot 0 is the
    emulated board, robots 1..K native engines (runtime/engine.py) that make its neighbours'
    messages.  Each tick's frames (SENSE, then the K layer-0 and K layer-1 messages) are queued at
    once on a UART without wire time (--baud 0), so the window from the SENSE's first byte entering
    the RX FIFO to the ACTION's last byte written is the board's own work: frame decoding, features,
    the three policy stages, encoding.  Per K: {"k", "tick_cycles", "stages": [a, b, c] cycles,
    "exact": the board's frames equal native board 0's}; with `profile`, "profile": cycles per
    function over the last tick (from the previous ACTION's last byte to this one's)."""
    from swarmform.runtime.emulated import Rp2040Engine, build_image
    from swarmform.runtime.engine import open_engine
    from swarmform.spec import protocol as P

    image = build_image(policy, None, copy_to_ram=copy_to_ram)
    fns = _symbols(image.with_suffix(".elf"), ("policy_stage_a", "policy_stage_b", "policy_stage_c"))
    rows = []
    for k in ks:
        team = _scene(k + 1)
        natives = [open_engine("native", Path(policy), i, 5000) for i in range(k + 1)]
        extra = ("--fn", ",".join(f"{n[-1]}={a:#x}" for n, a in fns.items()))
        if profile:
            ranges = _function_ranges(image.with_suffix(".elf"), Path(tempfile.mkdtemp()) / "ranges.txt")
            extra += ("--prof", str(ranges))
        eng = Rp2040Engine(image, baud=RP2040JS_BAUD if baud is None else baud, trace=True, extra=extra)
        frames: list = []
        got = __import__("queue").Queue()
        eng.attach(got.put)
        exact = True
        try:
            for i, (ep, _) in enumerate(team):
                natives[i].feed(P.encode("EPISODE", ep), 0)
            eng.feed(P.encode("EPISODE", team[0][0]), 0)
            for t in range(1, ticks + 1):
                sense = [P.encode("SENSE", {"tick": t, **se}) for _, se in team]
                m0 = [natives[i].feed(sense[i], 0) for i in range(k + 1)]
                m0 = [next(w for w in ws if P.frame_head(w)[2] == 0) for ws in m0]
                m1 = _exchange(natives, m0)
                m1w = [next(w for w in ws if P.frame_head(w)[2] == 1) for ws in m1]
                act = _exchange(natives, m1w)
                want = [m0[0], *m1[0], *act[0]]
                eng.feed(sense[0] + b"".join(m0[1:]) + b"".join(m1w[1:]), 0)
                mine = [got.get(timeout=600) for _ in want]
                exact &= [P.decode(w) for w in mine] == [P.decode(w) for w in want]
                frames.append(mine)
        finally:
            eng.close()
            for n in natives:
                n.close() if hasattr(n, "close") else None
        rx = [ln.split() for ln in eng.stderr_text().splitlines() if ln.startswith("rx ")]
        tx = [ln.split() for ln in eng.stderr_text().splitlines() if ln.startswith("tx ")]
        fn = [ln.split() for ln in eng.stderr_text().splitlines() if ln.startswith("fn ")]
        per_tick_in, per_tick_out = 1 + 2 * k, 3
        t = ticks - 1  # the last tick
        start = int(rx[1 + t * per_tick_in][1])  # after EPISODE: SENSE, 2K messages per tick
        end = int(tx[1 + t * per_tick_out + 2][1])  # after HELLO: m0, m1, ACTION per tick
        stages = [int(c) for _, _, c in fn[3 * t:3 * t + 3]]
        row = {"k": k, "tick_cycles": end - start, "stages": stages, "exact": bool(exact), "ram": copy_to_ram}
        if profile:
            prof = [_prof(ln) for ln in eng.stderr_text().splitlines() if ln.startswith("prof")]
            a, b = prof[1 + (t - 1) * per_tick_out + 2], prof[1 + t * per_tick_out + 2]
            row["profile"] = dict(sorted(((n, c - a.get(n, 0)) for n, c in b.items() if c > a.get(n, 0)),
                                         key=lambda kv: -kv[1]))
        rows.append(row)
    return rows


def rp2040js_section(policy: Path, ks=RP2040JS_KS) -> tuple[list[dict], str | None]:
    """Both images' rows, or ([], why) where rp2040js, the SDK or the boot ROM is missing."""
    from swarmform.runtime import emulated
    from swarmform.toolchain import pico_build

    try:
        emulated.node()
        emulated.find_bootrom()
        pico_build.find_sdk()
        emulated.ensure_runner()
    except InputError as exc:
        return [], str(exc)
    return [*rp2040js_ticks(policy, ks), *rp2040js_ticks(policy, ks, copy_to_ram=True)], None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(MODELS / "n10.pt"))
    ap.add_argument("--calib", type=int, default=4, help="export calibration episodes (int8)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--profile", action="store_true",
                    help="also print each run's instructions per function symbol")
    ap.add_argument("--no-rp2040js", action="store_true",
                    help="skip the rp2040js cycle count of the SDK image (node, SDK, boot ROM)")
    args = ap.parse_args(argv)
    from swarmform.export.commands import export

    rows, safety = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        exported: dict[tuple[str, str], Path] = {}
        for target, scheme in RUNS:
            key = (target if scheme == "int8" else "host", scheme)  # the int8 calibration is per model
            if key not in exported:
                exported[key] = Path(tmp) / f"{key[0]}-{scheme}"  # one folder per export
                export(args.model, scheme, exported[key], key[0], args.calib, False, log=lambda *a: None)
            k_max = int(header_defines(exported[key])["POLICY_K_MAX"])
            for k in sorted({k_max, K_CHECK}, reverse=True):
                r = run_tick(target, exported[key], k, profile=args.profile)
                r.pop("inputs"), r.pop("outputs")
                rows.append(r)
            if target not in safety:
                safety[target] = (scheme, run_safety(target, exported[key]))
        keep = Path(tempfile.mkdtemp(prefix="swarmform-bench-"))  # the SDK image's export outlives tmp
        rp2040_policy = Path(shutil.copytree(exported[("rp2040", "int8")], keep / "rp2040-int8"))
    print("one control tick (policy stages a+b+c), unicorn instruction counts; ms assumes ~1 "
          "instruction/cycle at the chip clock\n(soft float on the M0+ and rv32imc: each float op "
          "is a library call)")
    hdr = (f"{'target':<8} {'scheme':<6} {'nbrs':>4} {'instructions':>12} {'a/b/c':>24} {'est ms':>7} "
           f"{'MACs':>6} {'instr/MAC':>9} {'flash B':>8} {'RAM B':>6}")
    print(hdr)
    for r in rows:
        abc = "/".join(map(str, r["stages"]))
        print(f"{r['target']:<8} {r['scheme']:<6} {r['neighbours']:>4} {r['instructions']:>12} {abc:>24} "
              f"{r['ms']:>7.3f} {r['macs']:>6} {r['instructions'] / r['macs']:>9.2f} {r['flash']:>8} "
              f"{r['static_ram']:>6}")
    if args.profile:
        for r in rows:
            print(f"\n{r['target']} {r['scheme']} at {r['neighbours']} neighbours: instructions per function")
            for name, n in r["functions"].items():
                if n * 200 >= r["instructions"]:  # >= 0.5 % of the tick
                    print(f"  {n:>9} {100 * n / r['instructions']:5.1f}%  {name}")
    print("\nthe safety layer (firmware/core/safety.c), one call a tick, unicorn instruction counts of "
          "the same images: 'clear' 16 neighbours out of reach (the command kept), 'boxed' 6 at 33 mm all "
          "round (the worst case: every candidate checked)")
    for target, (scheme, counts) in safety.items():
        print(f"{target:<8} {scheme:<6} " + "  ".join(
            f"{k} {v:>7} instructions ({v / (CLOCK_MHZ[target] * 1e3):.3f} ms)" for k, v in counts.items()))
    chk = next(r for r in rows if r["target"] == "rp2040" and r["neighbours"] == K_CHECK)
    cyc, why = ([], "--no-rp2040js") if args.no_rp2040js else rp2040js_section(rp2040_policy)
    if cyc:
        instr = {k: run_tick("rp2040", rp2040_policy, k)["instructions"] for k in RP2040JS_KS}
        print(f"\nRP2040 int8 board tick in rp2040js cycles (SDK image, firmware/ports/pico, UART0 at "
              f"{RP2040JS_BAUD:,} baud; SENSE's first byte in -> ACTION's last byte out, so the tick "
              f"includes the 1 + 2K input frames' wire time, 0.1 us a byte; ms at {CLOCK_MHZ['rp2040']} MHz)")
        print(f"{'nbrs':>4} {'code':>5} {'tick cycles':>11} {'ms':>6} {'stages a/b/c cycles':>24} "
              f"{'stages':>7} {'unicorn instr a+b+c':>19} {'exact':>5}")
        for r in cyc:
            st = sum(r["stages"])
            print(f"{r['k']:>4} {'RAM' if r['ram'] else 'flash':>5} {r['tick_cycles']:>11} "
                  f"{r['tick_cycles'] / (CLOCK_MHZ['rp2040'] * 1e3):>6.3f} "
                  f"{'/'.join(map(str, r['stages'])):>24} {st:>7} {instr[r['k']]:>19} "
                  f"{'yes' if r['exact'] else 'NO':>5}")
        print(RP2040JS_NOTE)
        c8 = next(r for r in cyc if r["k"] == K_CHECK and not r["ram"])
        checks = [("policy stages a+b+c at K=8 (rp2040js cycles, code in flash)", sum(c8["stages"]),
                   POLICY_CYCLES_MAX, "cycles"),
                  ("whole board tick at K=8 (rp2040js)", c8["tick_cycles"] / (CLOCK_MHZ["rp2040"] * 1e3),
                   TICK_MS_MAX, "ms")]
        print(f"previous (bde0cb8) at K=8: stages {PREVIOUS['stage_cycles']:,} cycles, tick "
              f"{PREVIOUS['tick_cycles']:,} cycles, {PREVIOUS['macs']:,} MACs; now {sum(c8['stages']):,}, "
              f"{c8['tick_cycles']:,}, {chk['macs']:,} MACs "
              f"({sum(c8['stages']) / chk['macs']:.2f} cycles a MAC; the floor is 1)")
        if args.profile:
            prof = rp2040js_ticks(rp2040_policy, (K_CHECK,), profile=True)[0]["profile"]
            total = sum(c for n, c in prof.items() if "@" not in n)
            print(f"\nwhole tick at K={K_CHECK}, rp2040js cycles per function (flat; 'other' has no symbol, "
                  f"split by 4 KB region, other@2000 is the boot ROM's float code):")
            for name, c in prof.items():
                if c * 200 >= total:
                    print(f"  {c:>9} {100 * c / total:5.1f}%  {name}")
        ok_exact = all(r["exact"] for r in cyc)
    else:
        print(f"\nrp2040js cycles: not measured ({why}); the policy is judged on instructions")
        checks = [("policy stages a+b+c at K=8 (unicorn instructions, ~1/cycle)", chk["instructions"],
                   POLICY_CYCLES_MAX, "instructions")]
        ok_exact = True
    ok = ok_exact
    checks += [("flash", chk["flash"], min(FLASH_MAX, PREVIOUS["flash"]), "B"),
               ("static RAM", chk["static_ram"], min(RAM_MAX, PREVIOUS["static_ram"]), "B")]
    for what, val, lim, unit in checks:
        verdict = "PASS" if val <= lim else "FAIL"
        ok &= verdict == "PASS"
        shown = f"{val:,}" if isinstance(val, int) else f"{val:,.3f}"
        print(f"RP2040 int8 {what}: {shown} {unit} <= {lim:,g} {unit}: {verdict}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
