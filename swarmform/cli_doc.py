"""docs/cli.md, generated from the parsers: every subcommand, its usage, every option with its help
and default, as `swarmform CMD --help` shows them.  `python -m swarmform.generated` writes it with
every other generated file (`--check`: exit 1 if it is not what the parsers say).

The text is formatted here, not by argparse's HelpFormatter (whose wrapping follows the terminal and
the Python version): usage lines wrap at WIDTH on whole options, help texts stay one line each.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from swarmform import cli
from swarmform.models import DIR as MODELS

DOC = Path(__file__).resolve().parent.parent / "docs" / "cli.md"
WIDTH = 100  # usage lines
PACKAGE = str(Path(MODELS).parent)  # defaults inside the installed package are shown relative to it
REGENERATE = "python -m swarmform.generated"


def subcommand_parsers(parser: argparse.ArgumentParser, prefix: str = "") -> dict:
    """'firmware build' -> its parser, for every subcommand at any depth, in the parser's order."""
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                full = f"{prefix} {name}".strip()
                out[full] = sub
                out.update(subcommand_parsers(sub, full))
    return out


def _metavar(action: argparse.Action) -> str:
    """An option's argument as argparse's usage writes it: `N`, `{bc,ppo,all}`, `SIGMA [SIGMA ...]`."""
    if action.metavar is not None:
        name = action.metavar
    elif action.choices is not None:
        name = "{" + ",".join(map(str, action.choices)) + "}"
    else:
        name = action.dest.upper() if action.option_strings else action.dest
    n = action.nargs
    if isinstance(name, tuple):
        return " ".join(name)
    if n is None:
        return name
    if isinstance(n, int):
        return " ".join([name] * n)
    return {"?": f"[{name}]", "*": f"[{name} ...]", "+": f"{name} [{name} ...]",
            argparse.PARSER: f"{name} ...", argparse.REMAINDER: "..."}[n]


def _is_switch(action: argparse.Action) -> bool:
    return action.option_strings and action.nargs == 0


def _invocation(action: argparse.Action) -> str:
    """How the option is written: `--shape SHAPE`, `--held-out, --no-held-out`, `run`."""
    if not action.option_strings:
        return _metavar(action)
    names = ", ".join(action.option_strings)
    return names if _is_switch(action) else f"{names} {_metavar(action)}"


def _usage_token(action: argparse.Action) -> str:
    if not action.option_strings:
        return _metavar(action)
    if isinstance(action, argparse.BooleanOptionalAction):
        text = " | ".join(action.option_strings)  # [--held-out | --no-held-out]
    elif _is_switch(action):
        text = action.option_strings[0]
    else:
        text = f"{action.option_strings[0]} {_metavar(action)}"
    return text if action.required else f"[{text}]"


def usage(parser: argparse.ArgumentParser) -> str:
    """The usage line (optionals, then positionals, as argparse orders them), wrapped at WIDTH."""
    actions = [a for a in parser._actions if a.help is not argparse.SUPPRESS]
    tokens = [_usage_token(a) for a in actions if a.option_strings]
    tokens += [_usage_token(a) for a in actions if not a.option_strings]
    lines, indent = [parser.prog], " " * (len(parser.prog) + 1)
    for token in tokens:
        if len(lines[-1]) + 1 + len(token) > WIDTH and lines[-1].strip():
            lines.append(indent + token)
        else:
            lines[-1] += " " + token
    return "\n".join(lines)


def _shown(value):
    """A default as --help shows it, but a path inside the package relative to it (no checkout's path)."""
    text = str(value)
    return text[len(PACKAGE) + 1:] if text.startswith(PACKAGE + "/") else value


def help_text(action: argparse.Action, prog: str) -> str:
    """The option's help as `--help` prints it, on one line (cli.help_string's rule, %-expanded)."""
    params = {k: v for k, v in vars(action).items() if v is not argparse.SUPPRESS}
    params.update(prog=prog, default=_shown(action.default))
    return cli.help_string(action) % params


def _markdown(text: str) -> str:
    """Plain help text as Markdown: `*` and `<` escaped outside `code` spans."""
    parts = text.split("`")
    for k in range(0, len(parts), 2):
        parts[k] = parts[k].replace("*", r"\*").replace("<", r"\<")
    return "`".join(parts)


def _option_line(action: argparse.Action, prog: str) -> str:
    line = f"- `{_invocation(action)}`"
    text = help_text(action, prog)
    if action.required:
        line += " (required)"
    return f"{line}: {_markdown(text)}" if text else line


def section(name: str, parser: argparse.ArgumentParser) -> list[str]:
    command = cli.BY_NAME.get(name)
    lines = [f"## `{parser.prog}`", ""]
    if command:
        lines += [_markdown(command.help), ""]
    if parser.description and parser.description != (command.help if command else None):
        lines += [_markdown(parser.description), ""]
    lines += ["```text", usage(parser), "```", ""]
    listed = (argparse._HelpAction, argparse._SubParsersAction)  # -h: in the intro; subcommands: below
    actions = [a for a in parser._actions if not isinstance(a, listed)]
    lines += [_option_line(a, parser.prog) for a in actions if not a.option_strings]
    lines += [_option_line(a, parser.prog) for a in actions if a.option_strings]
    nested = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for a in nested:
        lines.append(f"- subcommands: {', '.join(f'`{n}`' for n in a.choices)}")
    if command:
        lines += ["", f"Example: `{command.example}`"]
    return lines + [""]


def render() -> str:
    """The whole of docs/cli.md."""
    top = cli.build_parser()
    subs = subcommand_parsers(top)
    lines = ["# The `swarmform` command line", "",
             f"<!-- generated from the parsers by `{REGENERATE}`: edit the options in their rooms -->",
             "", "Every command also takes `-h, --help` (its own help, with an example) and exits 2 on a bad "
             "argument or input file.", ""]
    lines += [f"- [`swarmform {name}`](#{_anchor(sub.prog)}): {_markdown(cli.BY_NAME[name].help)}"
              for name, sub in subs.items()]
    lines.append("")
    lines += section("", top)
    for name, sub in subs.items():
        lines += section(name, sub)
    return "\n".join(lines).rstrip("\n") + "\n"


def _anchor(title: str) -> str:
    """GitHub's heading anchor of `## \\`TITLE\\``: lower case, spaces to '-', punctuation dropped."""
    return "".join(c for c in title.lower().replace(" ", "-") if c.isalnum() or c in "-_")


def outputs() -> dict[Path, str]:
    """The file generated from here: docs/cli.md -> its text."""
    return {DOC: render()}
