"""docs/cli.md is what the parsers say (swarmform/cli_doc.py): regenerated, not hand-edited."""

from __future__ import annotations

import argparse
import re

from swarmform import cli_doc
from swarmform.cli import build_parser

REGENERATE = "python -m swarmform.generated"


def _sections(text: str) -> dict[str, str]:
    """'swarmform train' -> its section of docs/cli.md."""
    parts = re.split(r"^## `(swarmform[^`]*)`$", text, flags=re.M)
    return dict(zip(parts[1::2], parts[2::2], strict=True))


def test_docs_cli_md_is_what_the_parsers_say():
    assert cli_doc.DOC.exists(), f"docs/cli.md is missing: run `{REGENERATE}`"
    assert cli_doc.DOC.read_text() == cli_doc.render(), \
        f"docs/cli.md is stale (the parsers changed): run `{REGENERATE}` and commit docs/cli.md"


def test_every_option_of_every_parser_is_in_docs_cli_md():
    sections = _sections(cli_doc.DOC.read_text())
    parsers = {"": build_parser(), **cli_doc.subcommand_parsers(build_parser())}
    missing = []
    for name, parser in parsers.items():
        title = f"swarmform {name}".strip()
        text = sections.get(title)
        if text is None:
            missing.append(f"{title}: no section")
            continue
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                names = ["[-h]"]  # every usage line; the intro names --help once
            elif isinstance(action, argparse._SubParsersAction):
                names = [f"`{sub}`" for sub in action.choices]
            elif action.option_strings:
                names = [f"`{', '.join(action.option_strings)}"]
            else:
                names = [f"- `{action.metavar or action.dest}`"]
            missing += [f"{title}: {n}" for n in names if n not in text]
            own_help = not isinstance(action, (argparse._HelpAction, argparse._SubParsersAction))
            if own_help and action.help and "%" not in action.help:
                first = action.help.split(";")[0].replace("*", r"\*").replace("<", r"\<")
                if first not in text:
                    missing.append(f"{title}: the help of {action.dest}")
    assert not missing, "\n".join(missing)


def test_the_rendering_does_not_follow_the_terminal(monkeypatch):
    text = cli_doc.render()
    monkeypatch.setenv("COLUMNS", "40")
    assert cli_doc.render() == text
    assert cli_doc.PACKAGE not in text and "../shared" not in text  # no checkout's own paths
