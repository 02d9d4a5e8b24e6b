"""Every committed generated file equals what its definition generates (`python -m swarmform.generated`),
and the command notices a stale one: the C headers, PROTOCOL.md's tables, the ESP32 Kconfig defaults,
the kernels' constants and the command-line reference cannot drift from their one definition."""

from __future__ import annotations

import subprocess
import sys

from tools import HANG_GUARD_S

from swarmform import generated


def test_every_generated_file_is_up_to_date():
    files = generated.outputs()
    # protocol_defs.h, PROTOCOL.md, link_timing.h, Kconfig.projbuild, nn_consts.h, docs/cli.md
    assert {p.name for p in files} >= {"protocol_defs.h", "PROTOCOL.md", "link_timing.h", "Kconfig.projbuild",
                                       "nn_consts.h", "cli.md"}
    old = generated.stale(files)
    assert not old, f"stale: {[str(p) for p in old]}; run: {generated.COMMAND}"


def test_the_check_command_passes_on_the_committed_tree():
    run = subprocess.run([sys.executable, "-m", "swarmform.generated", "--check"], capture_output=True,
                         text=True, timeout=HANG_GUARD_S)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "STALE" not in run.stdout


def test_a_stale_file_is_named_and_fails_the_check(tmp_path, monkeypatch):
    """A generated file edited by hand (or its definition changed) fails --check, naming that file."""
    files = generated.outputs()
    victim = tmp_path / "protocol_defs.h"
    victim.write_text("/* edited by hand */\n")
    texts = list(files.values())
    fake = {victim: texts[0], **{tmp_path / f"ok{i}": t for i, t in enumerate(texts)}}
    for p, text in fake.items():
        if p != victim:
            p.write_text(text)
    monkeypatch.setattr(generated, "outputs", lambda: fake)
    assert generated.stale(fake) == [victim]
    assert generated.main(["--check"]) == 1
    assert generated.main([]) == 0 and victim.read_text() == fake[victim]  # rewritten
    assert generated.main(["--check"]) == 0
