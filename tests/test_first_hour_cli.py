"""Issue 17, a newcomer's first hour at the command line: one torch thread for small-batch commands (4),
no wall-clock limit that a slow machine can break (5), help and input errors before any heavy import
(6), an export that never overwrites what it did not write (7), a bad model file's message (9), and
--version, defaults, examples and next steps in the help and the demo (12)."""

from __future__ import annotations

import argparse
import json
import random
import re
import subprocess
import sys
import zipfile
from importlib.metadata import version as dist_version
from pathlib import Path

import pytest
from tools import HANG_GUARD_S

from swarmform.cli import build_parser, main
from swarmform.spec.errors import InputError

REPO = Path(__file__).resolve().parent.parent
N10 = REPO / "models" / "n10.pt"
HEAVY = ("torch", "numpy", "zenoh", "onnx", "onnxruntime", "scipy", "matplotlib")


# ---- 4. one torch thread unless --threads ---------------------------------------------------------
class _Stop(InputError):
    """Raised by a patched step once it has recorded what it saw."""


@pytest.fixture
def two_threads():
    """torch at 2 threads (its default on this 2-core machine) whatever ran before; restored after."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield torch
    torch.set_num_threads(before)


def _recorder(torch, seen: list):
    def step(*_a, **_k):
        seen.append(torch.get_num_threads())
        raise _Stop("stopped by the test")

    return step


def test_the_demo_exports_with_one_torch_thread(two_threads, monkeypatch, tmp_path, capsys):
    import swarmform.export.commands as ec

    seen: list[int] = []
    monkeypatch.setattr(ec, "export", _recorder(two_threads, seen))
    assert main(["demo", "--out", str(tmp_path / "d")]) == 2
    assert seen == [1], "the demo's int8 export ran with torch's default thread pool"
    assert main(["demo", "--out", str(tmp_path / "d"), "--threads", "2"]) == 2
    assert seen == [1, 2]


@pytest.mark.parametrize("command,patch,argv", [
    ("export", ("swarmform.export.commands", "export"),
     ["--model", str(N10), "--quant", "f32", "--out", "OUT"]),
    ("verify", ("swarmform.export.verify", "verify"), ["OUT"]),
    ("teacher", ("swarmform.trainer.commands", "run_protocol"), ["--n", "3", "--shape", "triangular"]),
    ("eval", ("swarmform.trainer.commands", "run_protocol"), ["--model", str(N10), "--shape", "circular"]),
    ("run", ("swarmform.runtime.run", "run"),
     ["--boards", "3", "--shape", "triangular", "--model", str(N10), "--backend", "torch"]),
])
def test_small_batch_commands_use_one_torch_thread(two_threads, monkeypatch, tmp_path, command, patch,
                                                   argv):
    import importlib

    seen: list[int] = []
    monkeypatch.setattr(importlib.import_module(patch[0]), patch[1], _recorder(two_threads, seen))
    argv = [str(tmp_path) if a == "OUT" else a for a in argv]
    assert main([command, *argv]) == 2
    assert seen == [1], command
    assert main([command, *argv, "--threads", "2"]) == 2
    assert seen == [1, 2], command


def test_threads_must_be_positive(capsys):
    with pytest.raises(SystemExit) as info:
        main(["demo", "--threads", "0"])
    assert info.value.code == 2 and "--threads" in capsys.readouterr().err


# ---- 5. wall-clock limits in tests are hang guards ------------------------------------------------
FLOOR_S = 300  # a literal limit below this is a speed check in disguise
# Owned by another change of issue 17: drop a name from here once its limits are hang guards.
PENDING: set[str] = set()  # files still to be held to it (none)
LIMIT = re.compile(r"(?<![\w.])(?:timeout\s*=|timeout\s*:\s*float\s*=|monotonic\(\)\s*\+)\s*([0-9][0-9_.]*)")


def test_no_test_has_a_tight_wall_clock_limit():
    tight = []
    for path in sorted((REPO / "tests").glob("*.py")):
        if path.name in PENDING:
            continue
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            if "not a limit" in line:  # e.g. one connect attempt inside a hang-guarded retry loop
                continue
            for m in LIMIT.finditer(line):
                if float(m.group(1).replace("_", "")) < FLOOR_S:
                    tight.append(f"{path.name}:{lineno}: {line.strip()}")
            if re.search(r"\bdeadline\s*=\s*(?!None)[0-9]", line):
                tight.append(f"{path.name}:{lineno}: {line.strip()}")
    assert not tight, "wall-clock limits a slow machine can break (use tools.HANG_GUARD_S):\n" + \
        "\n".join(tight)


def test_hypothesis_has_no_deadline_and_the_guard_is_generous():
    from hypothesis import settings

    assert settings().deadline is None
    assert HANG_GUARD_S >= FLOOR_S


# ---- 6. help and input errors before any heavy import ---------------------------------------------
def _fresh(body: str) -> tuple[subprocess.CompletedProcess, list[str]]:
    """Run `body` in a fresh interpreter; the heavy modules it left loaded."""
    script = f"import sys\n{body}\nprint('LOADED', sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    r = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True,
                       timeout=HANG_GUARD_S)  # a hang guard
    m = re.search(r"^LOADED (\[.*\])$", r.stdout, re.M)
    assert m, r.stdout + r.stderr
    return r, json.loads(m.group(1).replace("'", '"'))


def _cli(argv: list[str]) -> tuple[subprocess.CompletedProcess, list[str]]:
    return _fresh(f"from swarmform.cli import main\ntry:\n    rc = main({argv!r})\n"
                  f"except SystemExit as exc:\n    rc = exc.code\nprint('RC', rc)")


def test_building_the_parser_imports_nothing_heavy():
    _, loaded = _fresh("from swarmform.cli import build_parser\nbuild_parser()")
    assert loaded == []


@pytest.mark.parametrize("argv,rc", [(["--help"], 0), (["--version"], 0), (["run", "--help"], 0),
                                     (["demo", "--help"], 0), (["export", "--quant", "nope"], 2),
                                     (["run", "--boards", "x"], 2)])
def test_help_version_and_argument_errors_import_nothing_heavy(argv, rc):
    r, loaded = _cli(argv)
    assert f"RC {rc}" in r.stdout, r.stdout + r.stderr
    assert loaded == [], argv


@pytest.mark.parametrize("argv,message", [
    (["run", "--boards", "3", "--shape", "nosuch.json", "--model", "x"], "nosuch.json: no such shape file"),
    (["teacher", "--n", "6", "--shape", "nosuch.json"], "nosuch.json: no such shape file"),
    (["eval", "--model", "x", "--shape", "nosuch.json"], "nosuch.json: no such shape file"),
    (["run", "--boards", "3", "--shape", "blob", "--model", "x"], "unknown shape 'blob'"),
])
def test_shape_file_errors_come_before_torch_and_zenoh(argv, message):
    r, loaded = _cli(argv)
    assert "RC 2" in r.stdout and message in r.stderr, r.stdout + r.stderr
    assert not {"torch", "zenoh", "onnx", "onnxruntime"} & set(loaded), loaded  # numpy: the shape parser


def test_the_world_is_still_importable_from_the_room():
    from swarmform.hil_sim import BUILTIN, World
    from swarmform.spec.world import DEFAULT

    assert World(3).n == 3 and "circular" in BUILTIN and DEFAULT.d > 0


# ---- 7. export refuses a folder holding anything but the same export ------------------------------
def _export(out, quant="f32", *extra):
    return main(["export", "--model", str(N10), "--quant", quant, "--out", str(out), *extra])


def test_export_refuses_the_same_model_in_another_scheme_or_target(tmp_path, capsys):
    out = tmp_path / "e"
    assert _export(out) == 0
    assert _export(out) == 0  # the same export again, in place
    capsys.readouterr()
    before = (out / "manifest.json").read_text()
    assert _export(out, "w8a32") == 2
    err = capsys.readouterr().err
    assert "already holds the f32 export for host" in err and "w8a32 for host" in err and "--force" in err
    assert _export(out, "f32", "--target", "esp32") == 2
    assert "already holds the f32 export for host" in capsys.readouterr().err
    assert (out / "manifest.json").read_text() == before  # nothing was touched
    assert _export(out, "w8a32", "--force") == 0
    assert json.loads((out / "manifest.json").read_text())["scheme"] == "w8a32"


def test_export_refuses_a_folder_with_unrelated_files(tmp_path, capsys):
    out = tmp_path / "notes"
    out.mkdir()
    (out / "thesis.md").write_text("mine")
    (out / "data").mkdir()
    assert _export(out) == 2
    err = capsys.readouterr().err
    assert "data/" in err and "thesis.md" in err and "no export writes" in err
    assert sorted(p.name for p in out.iterdir()) == ["data", "thesis.md"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _export(empty) == 0  # an empty folder is fine
    (empty / "report.json").write_text("{}")  # an export plus a stray file: refused too
    assert _export(empty) == 2
    assert "report.json" in capsys.readouterr().err
    assert _export(out, "f32", "--force") == 0 and (out / "thesis.md").exists()


# ---- 9. a file that is not a model: what is wrong with it, never how to load it unsafely -----------
class Gadget:
    def __reduce__(self):
        return (print, ("this would run",))


def _zip_with_garbage_pickle(path: Path) -> Path:
    import torch

    torch.save({"a": 1}, path.with_suffix(".tmp"))
    with zipfile.ZipFile(path.with_suffix(".tmp")) as zin, zipfile.ZipFile(path, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            garbage = b"\x80\x02" + random.Random(7).randbytes(200)  # fixed: a test must not draw its case
            zout.writestr(info, garbage if info.filename.endswith("data.pkl") else data)
    return path


def _make(kind: str, path: Path) -> Path:
    import torch

    if kind == "random":
        path.write_bytes(random.Random(3).randbytes(4096))
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "garbage-pickle":
        _zip_with_garbage_pickle(path)
    elif kind == "code":
        torch.save({"format": "swarmform-model", "x": Gadget()}, path)
    return path


@pytest.mark.parametrize("kind,what", [("random", "not a torch zip archive"), ("empty", "the file is empty"),
                                       # garbage bytes stop torch's unpickler in its own ways (an
                                       # UnpicklingError, or an IndexError from inside it)
                                       ("garbage-pickle", ("unpickling failed", "unreadable torch archive")),
                                       ("code", "unpickling failed")])
def test_a_bad_model_file_says_what_is_wrong_and_nothing_unsafe(kind, what, tmp_path, capsys):
    path = _make(kind, tmp_path / "model.pt")
    assert main(["eval", "--model", str(path)]) == 2
    err = capsys.readouterr().err
    whats = (what,) if isinstance(what, str) else what
    assert any(f"{path}: not a swarmform model file ({w}" in err for w in whats), err
    assert "weights_only" not in err and "safe_globals" not in err and "Re-running" not in err, err
    assert len(err.splitlines()) == 1 and "\x1b" not in err, err  # one plain line


# ---- 12. --version, defaults and an example in every help, next steps after the demo --------------
def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"swarmform {dist_version('swarmform')}"


def _parsers():
    """(name, parser) of every subcommand, nested ones too ('firmware build')."""
    def walk(prefix, parser):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield f"{prefix} {name}".strip(), sub
                    yield from walk(f"{prefix} {name}".strip(), sub)

    return list(walk("", build_parser()))


def _option_blocks(text: str) -> dict[str, str]:
    """option string -> its help block, from a parser's formatted help."""
    blocks, current = {}, None
    for line in text.splitlines():
        m = re.match(r"^  (-[-\w]+)", line)
        if m:
            current = m.group(1)
            blocks[current] = line
        elif current and line.startswith("      "):
            blocks[current] += " " + line.strip()
        else:
            current = None
    return blocks


def test_every_option_with_a_default_shows_it():
    missing = []
    for name, parser in _parsers():
        blocks = _option_blocks(parser.format_help())
        for action in parser._actions:
            if (not action.option_strings or action.required or action.nargs == 0
                    or action.default in (None, argparse.SUPPRESS)):
                continue
            block = blocks[action.option_strings[0]]
            if "default" not in block:
                missing.append(f"swarmform {name} {action.option_strings[0]}: {block.strip()}")
    assert not missing, "\n".join(missing)
    run = _option_blocks(dict(_parsers())["run"].format_help())  # the runtime room's own parser
    assert "(default: 60.0)" in run["--join-timeout"] and "--slots" not in run  # the boards claim their slots


def test_every_subcommand_shows_an_example():
    from swarmform.cli import EXAMPLES

    parsers = dict(_parsers())
    assert set(EXAMPLES) == set(parsers)
    for name, parser in parsers.items():
        text = parser.format_help()
        assert re.search(rf"^example: swarmform {name}( |$)", text, re.M), (name, text)


def test_the_demo_ends_with_the_next_commands(monkeypatch, tmp_path, capsys):
    import swarmform.export.commands as ec
    import swarmform.hil_sim.replay as rp
    import swarmform.runtime.commands as rc
    import swarmform.runtime.run as rr
    import swarmform.toolchain.host as th
    from swarmform import demo

    prog = tmp_path / "prog"
    prog.write_bytes(b"\0" * 10)
    monkeypatch.setattr(ec, "export", lambda *a, **k: {})
    monkeypatch.setattr(th, "build_host_port", lambda *a, **k: prog)
    monkeypatch.setattr(rr, "run", lambda *a, **k: None)
    monkeypatch.setattr(rc, "report", lambda *a, **k: None)
    monkeypatch.setattr(rp, "write_replay", lambda *a, **k: {})
    monkeypatch.setattr(demo, "switching", lambda *a, **k: tmp_path / "d" / "demo_switch.gif")
    monkeypatch.setattr(demo, "free_running", lambda *a, **k: None)
    assert main(["demo", "--out", str(tmp_path / "d")]) == 0
    lines = capsys.readouterr().out.rstrip().splitlines()
    tail = lines[lines.index("next, try:") + 1:]
    assert 3 <= len(tail) <= 5, tail
    for want in ("swarmform eval --model", "swarmform export", "swarmform verify",
                 "swarmform run --boards 10", "--loss", "swarmform replay", "swarmform firmware build"):
        assert any(want in line for line in tail), (want, tail)
    for line in tail:  # each one parses as a swarmform command line
        for cmd in line.split("#")[0].split("&&"):
            build_parser().parse_args(cmd.split()[1:])
