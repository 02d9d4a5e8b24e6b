"""Which room may import which: read from the import statements of every .py file (ast, nothing is
imported).  A room is a top-level folder mapped to swarmform.<room>; swarmform/ is the CLI on top.

    spec       -> (no other room): the definitions every room shares
    hil_sim    -> spec
    trainer    -> spec, hil_sim
    toolchain  -> spec, hil_sim, and the data packages swarmform.firmware / swarmform.models
    export     -> spec, hil_sim, trainer, toolchain
    runtime    -> spec, hil_sim, toolchain; trainer only inside a function body (lazy: its torch backend)
    swarmform  -> anything
    firmware, models (data packages) -> no room

So only swarmform/ imports swarmform.runtime, and runtime never imports export, not even lazily.
Relative imports stay inside their room, and nothing anywhere (tests/ and bench/ included) imports
the rooms' old top-level names (`import trainer`, `from export ...`).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
ROOMS = ("spec", "hil_sim", "trainer", "toolchain", "export", "runtime", "swarmform", "firmware", "models")
EVERYTHING = frozenset(ROOMS)
ALLOWED = {  # at module level (and so also lazily)
    "spec": frozenset(),
    "hil_sim": frozenset({"spec"}),
    "trainer": frozenset({"spec", "hil_sim"}),
    "toolchain": frozenset({"spec", "hil_sim", "firmware", "models"}),
    "export": frozenset({"spec", "hil_sim", "trainer", "toolchain"}),
    "runtime": frozenset({"spec", "hil_sim", "toolchain"}),
    "swarmform": EVERYTHING,
    "firmware": frozenset(),
    "models": frozenset(),
}
LAZY = {"runtime": frozenset({"trainer"})}  # only inside a function body
OLD_NAMES = frozenset(ROOMS) - {"swarmform"}
SKIP_DIRS = {".git", ".venv", "build", "runs", "out", "demo_out", "__pycache__", ".pytest_cache",
             ".ruff_cache", ".hypothesis"}


def allowed(room: str, lazy: bool) -> frozenset[str]:
    return ALLOWED[room] | {room} | (LAZY.get(room, frozenset()) if lazy else frozenset())


def target_room(parts: list[str]) -> str | None:
    """The room a dotted swarmform name lives in (None: not ours)."""
    if not parts or parts[0] != "swarmform":
        return None
    return parts[1] if len(parts) > 1 and parts[1] in ROOMS else "swarmform"


def package_of(rel: Path) -> list[str]:
    """The dotted package a file (path relative to the repo) sits in, under its installed name."""
    folder = list(rel.parent.parts)
    if not folder or folder[0] not in ROOMS:
        return folder
    return folder if folder[0] == "swarmform" else ["swarmform", *folder]


class Imports(ast.NodeVisitor):
    """(line, dotted target parts, lazy?, relative?) of every import, and of importlib.import_module /
    __import__ calls with a constant name."""

    def __init__(self, package: list[str]):
        self.package, self.depth, self.found = package, 0, []

    def _scope(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _scope

    def add(self, node, parts: list[str], relative: bool = False):
        self.found.append((node.lineno, parts, self.depth > 0, relative))

    def visit_Import(self, node):
        for a in node.names:
            self.add(node, a.name.split("."))

    def visit_ImportFrom(self, node):
        mod = node.module.split(".") if node.module else []
        if node.level:
            up = node.level - 1
            base = self.package[:len(self.package) - up] if up <= len(self.package) else ["<above-root>"]
            mod = base + mod
        if mod == ["swarmform"] or (node.level and not node.module):
            for a in node.names:  # `from swarmform import trainer`, `from . import x`
                self.add(node, [*mod, a.name], bool(node.level))
        else:
            self.add(node, mod, bool(node.level))

    def visit_Call(self, node):
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
        if (name in {"import_module", "__import__"} and node.args and isinstance(node.args[0], ast.Constant)
                and isinstance(node.args[0].value, str) and not node.args[0].value.startswith(".")):
            self.add(node, node.args[0].value.split("."))
        self.generic_visit(node)


def violations(source: str, rel: str) -> list[str]:
    """Every rule the file at `rel` (relative to the repo) with this source breaks, as 'rel:line: why'."""
    path = Path(rel)
    room = path.parts[0] if len(path.parts) > 1 and path.parts[0] in ROOMS else None
    v = Imports(package_of(path))
    v.visit(ast.parse(source, filename=rel))
    out = []
    for line, parts, lazy, relative in v.found:
        where = f"{rel}:{line}: {'.'.join(parts)}"
        if not relative and parts[0] in OLD_NAMES:
            out.append(f"{where}: the old top-level name {parts[0]!r} (use swarmform.{parts[0]})")
            continue
        target = target_room(parts)
        if relative and room is not None and target != room:
            out.append(f"{where}: a relative import leaves its room {room}")
            continue
        if room is None or target is None or target in allowed(room, lazy):
            continue
        if target in allowed(room, True):
            out.append(f"{where}: {room} may import {target} only inside a function body")
        else:
            out.append(f"{where}: {room} may not import {target}")
    return out


def python_files() -> list[Path]:
    files = []
    for p in sorted(REPO.rglob("*.py")):
        rel = p.relative_to(REPO)
        if not SKIP_DIRS & set(rel.parts[:-1]) and not any(s.endswith(".egg-info") for s in rel.parts):
            files.append(rel)
    return files


def test_the_rule_table_says_what_the_rooms_agreed():
    for room in ROOMS:
        reach = allowed(room, True)
        if room != "swarmform":
            assert "runtime" not in reach or room == "runtime", room
            assert "swarmform" not in reach, room
    assert "runtime" not in allowed("export", True)
    assert "export" not in allowed("runtime", True)
    assert "trainer" not in allowed("runtime", False) and "trainer" in allowed("runtime", True)


def test_every_room_and_test_file_is_read():
    files = python_files()
    rooms = {f.parts[0] for f in files if len(f.parts) > 1}
    assert set(ROOMS) <= rooms, set(ROOMS) - rooms
    assert {"tests", "bench"} <= rooms
    assert Path("tests/test_rooms.py") in files


def test_imports_keep_to_the_rooms():
    broken = [v for rel in python_files() for v in violations((REPO / rel).read_text(), rel.as_posix())]
    assert not broken, "import rules broken:\n" + "\n".join(broken)
    # and the scan sees the imports it judges (not a vacuous pass): runtime's lazy trainer import
    seen = Imports(package_of(Path("runtime/engine.py")))
    seen.visit(ast.parse((REPO / "runtime" / "engine.py").read_text()))
    assert any(target_room(parts) == "trainer" and lazy for _, parts, lazy, _ in seen.found)


BAD = [
    ("runtime/x.py", "from swarmform.trainer.actor import Actor\n", "only inside a function body"),
    ("runtime/x.py", "try:\n    import swarmform.trainer\nexcept ImportError:\n    pass\n",
     "only inside a function body"),
    ("runtime/x.py", "class C:\n    from swarmform.trainer import contract\n", "only inside a function body"),
    ("runtime/x.py", "def f():\n    from swarmform.export import commands\n",
     "runtime may not import export"),
    ("runtime/x.py", "def f():\n    from swarmform.demo import cmd_demo\n", "may not import swarmform"),
    ("export/x.py", "import swarmform.runtime.engine\n", "export may not import runtime"),
    ("export/x.py", "def f():\n    from swarmform import runtime\n", "export may not import runtime"),
    ("trainer/x.py", "import importlib\nimportlib.import_module('swarmform.runtime.engine')\n",
     "trainer may not import runtime"),
    ("trainer/x.py", "from swarmform.export.quantize import quantize\n", "trainer may not import export"),
    ("hil_sim/x.py", "from swarmform.trainer import actor\n", "hil_sim may not import trainer"),
    ("hil_sim/x.py", "from ..trainer import actor\n", "relative import leaves its room"),
    ("toolchain/x.py", "from swarmform.trainer.contract import K_MAX\n", "toolchain may not import trainer"),
    ("spec/x.py", "from swarmform.hil_sim.world import World\n", "spec may not import hil_sim"),
    ("spec/x.py", "def f():\n    from swarmform.toolchain import host\n", "spec may not import toolchain"),
    ("trainer/x.py", "from swarmform.models import DIR\n", "trainer may not import models"),
    ("firmware/__init__.py", "from swarmform.toolchain import host\n", "firmware may not import toolchain"),
    ("tests/test_x.py", "from trainer.actor import Actor\n", "old top-level name 'trainer'"),
    ("bench/x.py", "import toolchain.host as h\n", "old top-level name 'toolchain'"),
    ("swarmform/cli.py", "def f():\n    from runtime import commands\n", "old top-level name 'runtime'"),
]
GOOD = [
    ("runtime/x.py", "def f():\n    from swarmform.trainer.checkpoint import load_model\n"),
    ("runtime/x.py", "from swarmform.spec import protocol as P\nfrom . import slots\n"
                     "from .session_config import config\n"),
    ("runtime/x.py", "from swarmform.toolchain.host import CORE\nfrom swarmform.hil_sim import radio\n"),
    ("hil_sim/x.py", "from swarmform.spec.world import DEFAULT\nfrom swarmform.spec import limits\n"),
    ("export/x.py", "from swarmform.trainer import contract\n"
                    "from swarmform.toolchain.host import PolicyLib\n"),
    ("toolchain/x.py", "from swarmform.firmware import CORE\nfrom swarmform.models import DIR\n"),
    ("swarmform/cli.py", "from swarmform.runtime.commands import dispatch\nfrom . import demo\n"),
    ("tests/test_x.py", "from tools import require\nfrom port_link import Link\nimport swarmform.export\n"),
]


@pytest.mark.parametrize("rel,source,why", BAD)
def test_the_checker_reports_a_broken_rule(rel, source, why):
    found = violations(source, rel)
    assert len(found) == 1 and why in found[0], found


@pytest.mark.parametrize("rel,source", GOOD)
def test_the_checker_passes_what_the_rules_allow(rel, source):
    assert violations(source, rel) == []


def test_the_ground_floor_loads_without_torch_or_zenoh():
    """Every room, the C generators and a bare tool can read the shared definitions (spec/) without
    paying for torch or opening Zenoh: importing all of spec loads neither (a fresh interpreter)."""
    import subprocess
    import sys

    from tools import HANG_GUARD_S

    names = sorted(p.stem for p in (REPO / "spec").glob("*.py") if p.stem != "__init__")
    code = ("import sys\n" + "".join(f"import swarmform.spec.{n}\n" for n in names)
            + "print(sorted(m for m in ('torch', 'zenoh', 'onnx') if m in sys.modules))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]", run.stdout
    assert {"limits", "errors", "world", "features", "protocol", "link_timing", "keys"} <= set(names)
