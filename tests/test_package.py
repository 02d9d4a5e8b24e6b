"""`pip install .` for real: the wheel, installed (not editable) into a fresh venv, runs `swarmform
demo` from an empty folder outside the checkout, building the firmware from its own package data.

Nothing is downloaded: the wheel is built from a copy of the checkout with the dev venv's setuptools
(no build isolation, no index), the new venv has no pip (the dev venv's pip installs into it with
--python), and it reaches the third-party dependencies (torch, numpy, zenoh, ...) through a .pth
line naming the dev venv's site-packages.  A directory line in a .pth only appends that directory
to sys.path; the .pth files inside it are not run, so the dev venv's editable-install hook (which
maps swarmform onto this checkout) stays out, and the test checks that it does.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from tools import require

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
# Hang guards only (a slow, shared CI machine): never a timing assertion.
TIMEOUT = 900
SHAPES = ("triangular", "hexagonal", "circular", "rectangular")
# Checkout folders that are not sources: the copy the wheel is built from leaves them out, as a
# fresh clone would (and a stale build/lib or egg-info could otherwise leak into the wheel).
TOP_SKIP = {".git", ".venv", "build", "runs", "out", "demo_out", ".pytest_cache", ".ruff_cache",
            ".hypothesis"}
ANY_SKIP = ("__pycache__", "*.pyc", "*.egg-info")
# The folders mapped into the one import name (pyproject's [tool.setuptools.package-dir]).
ROOMS = {"swarmform": "swarmform", "hil_sim": "swarmform/hil_sim", "trainer": "swarmform/trainer",
         "export": "swarmform/export", "runtime": "swarmform/runtime", "toolchain": "swarmform/toolchain",
         "firmware": "swarmform/firmware", "models": "swarmform/models"}


def run(cmd: list, **kw) -> subprocess.CompletedProcess:
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=TIMEOUT, **kw)
    assert res.returncode == 0, f"{' '.join(map(str, cmd))} -> {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res


def copy_checkout(dst: Path) -> Path:
    def ignore(folder: str, names: list[str]) -> set[str]:
        skip = set(shutil.ignore_patterns(*ANY_SKIP)(folder, names))
        if Path(folder).resolve() == REPO:
            skip |= TOP_SKIP & set(names)
        return skip

    shutil.copytree(REPO, dst, ignore=ignore)
    return dst


def source_files(src: Path, folder: str) -> list[Path]:
    return sorted(p.relative_to(src / folder) for p in (src / folder).rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv folder, its site-packages, a clean env, the wheel's file names, the source copy, the wheel)."""
    base = tmp_path_factory.mktemp("package")
    src = copy_checkout(base / "src")
    dist = base / "dist"
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-index", "--no-build-isolation",
         "--no-cache-dir", "-w", dist, src])
    (wheel,) = dist.glob("swarmform-*.whl")
    names = zipfile.ZipFile(wheel).namelist()

    venv = base / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", venv])
    py = venv / "bin" / "python"
    site = Path(run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    pip_version = tuple(int(x) for x in re.findall(r"\d+", run([sys.executable, "-m", "pip", "--version"])
                                                   .stdout)[:2])
    assert pip_version >= (22, 3), "the dev venv's pip is too old for --python (needs 22.3)"
    # Installed before the .pth exists, so pip sees no other swarmform on the target's sys.path.
    run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", "--no-cache-dir",
         wheel])
    dev_sites = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    (site / "_swarmform_dev_deps.pth").write_text("".join(f"{d}\n" for d in dev_sites))

    home = base / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items()
           if k not in {"SWARMFORM_BUILD_DIR", "PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV",
                        "MPLCONFIGDIR", "CC"}}
    env.update(HOME=str(home), XDG_CACHE_HOME=str(home / ".cache"), PYTHONNOUSERSITE="1",
               PATH=f"{venv / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}")
    return venv, site, env, names, src, wheel


def test_the_wheel_holds_every_source_under_one_import_name(installed):
    _, _, _, names, src, wheel = installed
    files = {n for n in names if ".dist-info/" not in n}
    assert {n.split("/")[0] for n in files} == {"swarmform"}
    dist_info = [n for n in names if ".dist-info/" in n]
    assert {n.split("/")[0] for n in dist_info} == {"swarmform-0.1.0.dist-info"}
    for n in dist_info:
        if n.endswith("/top_level.txt"):
            assert zipfile.ZipFile(wheel).read(n).decode().split() == ["swarmform"]
    # every module of every room, under its swarmform.<room> name
    for folder, pkg in ROOMS.items():
        for rel in source_files(src, folder):
            if rel.suffix == ".py":
                assert f"{pkg}/{rel.as_posix()}" in files, f"{folder}/{rel} is not in the wheel"
    # package data: every firmware source (core, the ports' build files), the models, the host C
    for folder in ("firmware", "models"):
        for rel in source_files(src, folder):
            assert f"swarmform/{folder}/{rel.as_posix()}" in files, f"{folder}/{rel} is not in the wheel"
    for c in sorted((src / "toolchain").glob("*.c")):
        assert f"swarmform/toolchain/{c.name}" in files, f"toolchain/{c.name} is not in the wheel"
    for name in ("package.json", "package-lock.json", "run_image.mjs"):  # the RP2040 emulator's runner
        assert f"swarmform/toolchain/rp2040js/{name}" in files, f"toolchain/rp2040js/{name}: not in the wheel"
    assert not any("node_modules" in f for f in files)  # installed by npm ci on first use
    for must in ("swarmform/firmware/ports/host/Makefile", "swarmform/firmware/ports/qemu/mps2_an385.ld",
                 "swarmform/firmware/ports/esp32/sdkconfig.defaults",
                 "swarmform/firmware/ports/esp32/main/Kconfig.projbuild",
                 "swarmform/firmware/ports/pico/CMakeLists.txt", "swarmform/firmware/core/nn/nn.h",
                 "swarmform/models/n10.pt", "swarmform/toolchain/host_batch.c"):
        assert must in files
    # nothing from the tests or the benches
    for n in files:
        parts = n.split("/")
        assert not {"tests", "bench"} & set(parts), n
        assert not parts[-1].startswith("test_") and parts[-1] not in {"conftest.py", "tools.py"}, n


def test_installed_swarmform_is_the_wheel_not_the_checkout(installed, tmp_path):
    venv, site, env, *_ = installed
    probe = ("import sys, swarmform, swarmform.firmware as fw, swarmform.models as m, "
             "swarmform.spec.build_cache as b, swarmform.toolchain.host, torch\n"
             "print(swarmform.__file__); print(fw.ROOT); print(m.DIR); print(b.build_root())\n"
             "print(any('editable' in repr(f).lower() for f in sys.meta_path))")
    out = run([venv / "bin" / "python", "-c", probe], cwd=tmp_path, env=env).stdout.splitlines()
    pkg = (site / "swarmform").resolve()
    assert Path(out[0]).resolve() == pkg / "__init__.py"
    assert Path(out[1]).resolve() == pkg / "firmware"
    assert Path(out[2]).resolve() == pkg / "models"
    assert Path(out[3]).resolve().is_relative_to(Path(env["XDG_CACHE_HOME"]).resolve())
    assert out[4] == "False", "the dev venv's editable-install finder leaked into the new venv"
    res = run([venv / "bin" / "swarmform", "--help"], cwd=tmp_path, env=env)
    assert "demo" in res.stdout


def test_demo_runs_from_the_wheel_outside_the_checkout(installed, tmp_path):
    venv, site, env, *_ = installed
    real_cc = require("gcc")
    # A logging compiler: every build command, to see which sources it read and where it wrote.
    log = tmp_path / "cc.log"
    cc = tmp_path / "cc"
    cc.write_text(f"#!/bin/sh\nprintf '%s\\n' \"$*\" >> '{log}'\nexec '{real_cc}' \"$@\"\n")
    cc.chmod(0o755)
    cwd = tmp_path / "empty"
    cwd.mkdir()
    out = tmp_path / "demo"
    res = run([venv / "bin" / "swarmform", "demo", "--episodes", "1", "--horizon", "60", "--calib", "1",
               "--out", out], cwd=cwd, env={**env, "CC": str(cc)})
    pkg = (site / "swarmform").resolve()
    cache = Path(env["XDG_CACHE_HOME"]).resolve()

    # the table: one row per shape and the mean, and the same in the JSON
    lines = res.stdout.splitlines()
    for shape in (*SHAPES, "mean"):
        assert any(line.split()[:1] == [shape] for line in lines), f"no {shape} row:\n{res.stdout}"
    doc = json.loads((out / "demo.json").read_text())
    assert [r["shape"] for r in doc["rows"]] == list(SHAPES)
    assert (out / "demo_final.png").stat().st_size > 0

    # the export read the shipped model from the installed package
    manifest = json.loads((out / "n10-int8" / "manifest.json").read_text())
    assert Path(manifest["model"]["source"]).resolve() == pkg / "models" / "n10.pt"

    # the host build: from the installed firmware folder, into the user cache, never the checkout
    program = next(Path(w) for line in lines for w in line.split() if w.endswith("swarmform-board"))
    assert program.resolve().is_relative_to(cache), program
    cmds = [c.split() for c in log.read_text().splitlines()]
    assert cmds, "the demo built nothing with $CC"
    read = [Path(a) for c in cmds for a in c if a.endswith((".c", ".h", ".ld"))]
    read += [Path(a[2:]) for c in cmds for a in c if a.startswith("-I")]
    for p in read:
        p = p.resolve()
        assert not p.is_relative_to(REPO), f"a build read {p} from the checkout"
        assert p.is_relative_to(pkg) or p.is_relative_to(out.resolve()), p
    assert (pkg / "firmware" / "ports" / "host" / "main.c") in {p.resolve() for p in read}
    wrote = [Path(c[c.index("-o") + 1]).resolve() for c in cmds if "-o" in c]
    assert not any(w.is_relative_to(REPO) for w in wrote), wrote
    assert any(w.is_relative_to(cache / "swarmform" / "build") for w in wrote), wrote
