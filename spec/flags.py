"""Command-line options from a dataclass: one field, one option.

A command whose settings are a dataclass gets its options from the fields: the flag (`--field-name`),
the type (the annotation, None left out), the default (no default: a required option), and the help
(the field's `flag(help=...)`, else its comment in the source).  The parser, the command line a run
records and the config values a command fills are all read from the same fields, so none of them can
miss an option the others have.

    @dataclass(kw_only=True)
    class TrainOptions:
        n: int = flag()  # no default: required
        lr: float | None = flag(None, help="BC learning rate", sets={"bc": "lr"})  # -> BCConfig.lr

Torch-free and stdlib-only: `swarmform` builds every parser from these on each call.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import typing

KEY = "swarmform.flag"  # the metadata key of a field's option settings


def flag(default=dataclasses.MISSING, *, help: str | None = None, choices=None, metavar=None,
         action: str | None = None, sets: dict[str, str] | None = None, to=None):
    """A dataclass field that is a command-line option.  `action="store_true"`: a plain switch;
    `sets`: which field of which config the option fills (`{"bc": "iterations"}`), through `to`."""
    settings = {"help": help, "choices": choices, "metavar": metavar, "action": action,
                "sets": sets or {}, "to": to}
    return dataclasses.field(default=default, metadata={KEY: settings})


def _settings(f: dataclasses.Field) -> dict:
    return f.metadata.get(KEY, {})


def option_name(f: dataclasses.Field) -> str:
    return f"--{f.name.replace('_', '-')}"


def _arg_type(hint):
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if args else hint


def field_comments(cls) -> dict[str, str]:
    """Each field's comment (the lines above it and the one after it): its help when the field has
    no flag(help=...)."""
    out, above = {}, []
    for line in inspect.getsource(cls).splitlines()[1:]:
        text = line.strip()
        if text.startswith("#"):
            above.append(text.lstrip("# "))
        elif ":" in text and not text.startswith(('"', "'")):
            name = text.split(":", 1)[0].strip()
            after = text.split("#", 1)[1].strip() if "#" in text else ""
            out[name] = " ".join([*above, after]).strip()
            above = []
    return out


def add_fields(parser: argparse.ArgumentParser, cls, show_default: bool = False) -> None:
    """One option per field of `cls`, in field order.  show_default: every help ends with
    "(default: ...)", None included (otherwise the parser's formatter decides)."""
    hints, comments = typing.get_type_hints(cls), None
    for f in dataclasses.fields(cls):
        s = _settings(f)
        text = s.get("help")
        if text is None and not s:  # a plain field: its source comment is its help
            comments = comments if comments is not None else field_comments(cls)
            text = comments.get(f.name, "")
        if show_default:
            text = f"{text or ''} (default: %(default)s)"
        kwargs = {"help": text}
        if f.default is dataclasses.MISSING:
            kwargs["required"] = True
        else:
            kwargs["default"] = f.default
        kind = _arg_type(hints[f.name])
        if s.get("action"):
            kwargs["action"] = s["action"]
        elif kind is bool:  # --held-out / --no-held-out
            kwargs["action"] = argparse.BooleanOptionalAction
        elif kind is not str:
            kwargs["type"] = kind
        for key in ("choices", "metavar"):
            if s.get(key) is not None:
                kwargs[key] = s[key]
        parser.add_argument(option_name(f), **kwargs)


def _given(value) -> bool:
    """An option left unset: None (the config's own default) or a switch that is off."""
    return value is not None and value is not False


def command_line(prog: str, args: argparse.Namespace, cls) -> str:
    """The command line that sets what `args` sets: every option of `cls` that is given, in field order."""
    parts = [prog]
    for f in dataclasses.fields(cls):
        value = getattr(args, f.name)
        if _given(value):
            parts.append(option_name(f) if value is True else f"{option_name(f)} {value}")
    return " ".join(parts)


def config_values(args: argparse.Namespace, cls, config: str) -> dict:
    """{field: value} of the config named `config` that the given options of `cls` set (flag(sets=...))."""
    out = {}
    for f in dataclasses.fields(cls):
        s, value = _settings(f), getattr(args, f.name)
        if config in s.get("sets", {}) and _given(value):
            out[s["sets"][config]] = s["to"](value) if s.get("to") else value
    return out
