"""Every committed file that is generated from a definition, and the one command that writes them.

    python -m swarmform.generated            # rewrite every generated file
    python -m swarmform.generated --check    # exit 1 naming each stale file (tests/test_generated.py)

A generated file is never edited by hand: change its definition, then run the command.  Each source
module renders its files (`outputs(firmware) -> {path: text}`); a file that is prose around generated
blocks (PROTOCOL.md, Kconfig.projbuild) has only its blocks rewritten by its renderer; docs/cli.md is the
parsers' (swarmform/cli_doc.py).  This module
sits above every room because its sources do: the wire and link tables (spec), the kernels' constants
(export, from the trainer's actor) and the command line's reference (swarmform.cli).
"""

from __future__ import annotations

import sys
from pathlib import Path

COMMAND = "python -m swarmform.generated"


def outputs() -> dict[Path, str]:
    """Every generated file, path -> the text it must hold."""
    from swarmform import cli_doc
    from swarmform.export import nn_header
    from swarmform.firmware import ROOT as FIRMWARE
    from swarmform.spec import channel, link_timing, protocol_header

    out: dict[Path, str] = {}
    for render in (protocol_header.outputs, link_timing.outputs, channel.outputs, nn_header.outputs):
        out.update(render(FIRMWARE))
    if cli_doc.DOC.parent.is_dir():  # docs/ is a checkout's, not an installed package's
        out.update(cli_doc.outputs())
    return out


def stale(files: dict[Path, str]) -> list[Path]:
    """The files whose committed text differs from what is generated (or that are missing)."""
    return [p for p, text in files.items() if not p.is_file() or p.read_text() != text]


def main(argv: list[str]) -> int:
    files = outputs()
    if "--check" in argv:
        old = stale(files)
        for p in files:
            print(f"{p}: {f'STALE: run {COMMAND}' if p in old else 'up to date'}")
        return 1 if old else 0
    for p, text in files.items():
        if not p.is_file() or p.read_text() != text:
            p.write_text(text)
            print(f"wrote {p}")
        else:
            print(f"{p}: up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
