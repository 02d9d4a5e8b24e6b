"""The `swarmform` command: one door, each subcommand handled by the room that owns it.

Every subcommand is one row of COMMANDS below: its name, help and example, its room's options and
its room's handler; the parser, the examples, the threaded commands and the dispatch are all built
from that table.  The options come from light modules of the rooms (each room's options.py, or its
commands.py where that is light); a handler's module is imported only when its subcommand runs, so
`runtime` never loads `trainer` and a machine without a toolchain can still run the commands that do
not need one.  Building the parser imports nothing heavy (no torch, numpy, zenoh or onnx;
tests/test_first_hour_cli.py holds it to that): help, argument errors and shape-file errors come
back at once.  docs/cli.md is generated from it (swarmform/cli_doc.py).
"""

from __future__ import annotations

import argparse
import copy
import importlib
import sys
from collections.abc import Callable
from dataclasses import dataclass

from swarmform.demo import add_demo_arguments
from swarmform.export.options import add_export_arguments, add_quant_aware_arguments, add_verify_arguments
from swarmform.hil_sim.options import add_score_arguments
from swarmform.hil_sim.replay import add_replay_arguments
from swarmform.robustness import add_robustness_arguments
from swarmform.runtime.commands import (
    add_board_arguments,
    add_bridge_arguments,
    add_router_arguments,
    add_run_arguments,
)
from swarmform.spec.errors import InputError
from swarmform.toolchain.options import add_firmware_build_arguments, add_flash_arguments
from swarmform.trainer.options import (
    add_eval_arguments,
    add_plot_arguments,
    add_teacher_arguments,
    add_train_arguments,
)


@dataclass(frozen=True)
class Command:
    """One subcommand: the options its room defines, and the handler that runs it."""

    name: str  # "firmware build": the subcommand `build` of `swarmform firmware`
    help: str
    example: str  # shown at the end of its --help
    add_arguments: Callable | None  # the room's options (imports nothing heavy)
    handler: str | None  # "module:function", imported only when the command runs
    threaded: bool = False  # small batches of torch work: one torch thread unless --threads says more
    shapes: Callable | None = None  # args -> (shape, team size) pairs checked before torch or zenoh load


def _one_shape(args):
    return [(args.shape, args.n)]


COMMANDS = (
    Command("teacher", "run the BENCHMARK protocol with the spring teacher",
            "swarmform teacher --n 10 --shape all --seeds 5",
            add_teacher_arguments, "swarmform.trainer.commands:cmd_teacher", threaded=True,
            shapes=_one_shape),
    Command("train", "DAgger behaviour cloning, then MAPPO with a frozen-BC anchor",
            "swarmform train --n 10 --shapes all --out runs/n10",
            add_train_arguments, "swarmform.trainer.commands:cmd_train",
            shapes=lambda args: [(part.strip(), args.n) for part in args.shapes.split(",")]),
    Command("eval", "run the BENCHMARK protocol with a trained model",
            "swarmform eval --model models/n10.pt --shape hexagonal --plot finals.png",
            add_eval_arguments, "swarmform.trainer.commands:cmd_eval", threaded=True, shapes=_one_shape),
    Command("robustness", "the BENCHMARK protocol under radio and sensing faults",
            "swarmform robustness --model models/n10.pt --seeds 5",
            add_robustness_arguments, "swarmform.robustness:cmd_robustness", threaded=True),
    Command("plot", "draw a run folder's training curves to PNG", "swarmform plot runs/n10",
            add_plot_arguments, "swarmform.trainer.commands:cmd_plot"),
    Command("score", "re-score a --dump-final file", "swarmform score finals.jsonl",
            add_score_arguments, "swarmform.hil_sim.commands:cmd_score"),
    Command("export", "compile a model into policy_model.{h,c}, ONNX and a manifest",
            "swarmform export --model models/n10.pt --quant int8 --target rp2040 --out n10_int8",
            add_export_arguments, "swarmform.export.commands:cmd_export", threaded=True),
    Command("quant-aware", "fine-tune a model onto the int8 export grid (QAT): exporting it then loses "
            "nothing to weight rounding", "swarmform quant-aware --model models/n10.pt --out runs/qat_n10",
            add_quant_aware_arguments, "swarmform.export.quant_aware:cmd_quant_aware"),
    Command("verify", "parity report of an export folder; exit 1 if a bound breaks",
            "swarmform verify n10_int8 --json parity.json",
            add_verify_arguments, "swarmform.export.commands:cmd_verify", threaded=True),
    Command("firmware", "build the board firmware for a target",
            "swarmform firmware build --target host --policy n10_int8 --out fw_host", None, None),
    Command("firmware build", "core + exported policy (+ port) for one target; prints sizes",
            "swarmform firmware build --target pico --link usb --policy n10_int8 --out fw_pico",
            add_firmware_build_arguments, "swarmform.toolchain.firmware_build:cmd_firmware"),
    Command("flash", "check an image is for a board, then write it (esptool / UF2 drive)",
            "swarmform flash --board rp2040 --image fw_pico/swarmform_pico.uf2 --port /media/$USER/RPI-RP2",
            add_flash_arguments, "swarmform.toolchain.flash:cmd_flash"),
    Command("bridge", "join a board on a serial port to a run as board --id",
            "swarmform bridge --port /dev/ttyUSB0 --id 3 --connect tcp/10.0.0.2:7447",
            add_bridge_arguments, "swarmform.runtime.bridge:cmd_bridge"),
    Command("run", "a Zenoh router, the world and N boards here; episodes scored",
            "swarmform run --boards 10 --model n10_int8 --shape circular --loss 0.1",
            add_run_arguments, "swarmform.runtime.commands:cmd_run", threaded=True,
            shapes=lambda args: [(args.shape, args.boards)]),
    Command("board", "run boards that join a run at --connect (one Zenoh session)",
            "swarmform board --id 5-9 --connect tcp/127.0.0.1:7447 --model n10_int8",
            add_board_arguments, "swarmform.runtime.commands:cmd_board"),
    Command("router", "a Zenoh router for boards on this machine, joined to a run's router",
            "swarmform router --listen tcp/0.0.0.0:7448 --connect tcp/192.168.1.5:7447",
            add_router_arguments, "swarmform.runtime.commands:cmd_router"),
    Command("demo", "export n10 to int8 C, build the host firmware, 10 boards over Zenoh",
            "swarmform demo --out demo_out", add_demo_arguments, "swarmform.demo:cmd_demo", threaded=True),
    Command("replay", "animate one episode of a `run --record` log to a GIF",
            "swarmform replay demo_out/demo_log.jsonl --shape circular --out circular.gif",
            add_replay_arguments, "swarmform.hil_sim.replay:cmd_replay"),
)
BY_NAME = {c.name: c for c in COMMANDS}
EXAMPLES = {c.name: c.example for c in COMMANDS}
THREADED = tuple(c.name for c in COMMANDS if c.threaded)


def version() -> str:
    """The installed distribution's version, else (a bare checkout on sys.path) the package's."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("swarmform")
    except PackageNotFoundError:
        from swarmform import __version__

        return __version__


class _Version(argparse.Action):
    """--version, read only when asked (importlib.metadata costs as much as the rest of --help)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"swarmform {version()}")
        parser.exit(0)


def help_string(action: argparse.Action) -> str:
    """An option's help as --help shows it (before %-expansion): its text, then its default, unless the
    help already names it, the option is required, a flag, or has no default (None: off/unset); an
    option without help text gets the default alone.  docs/cli.md (cli_doc.py) uses the same rule."""
    text = action.help or ""
    if ("%(default)" in text or "default" in text.lower() or action.required
            or action.default in (None, argparse.SUPPRESS) or action.nargs == 0
            or not action.option_strings):
        return text
    return f"{text} (default: %(default)s)".strip()


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """help_string's help for every option.  Epilogs (the examples) keep their lines."""

    def _get_help_string(self, action):
        return help_string(action)

    def _format_action(self, action):
        if action.help is None and help_string(action):  # no help text: the default alone
            action = copy.copy(action)
            action.help = "(default: %(default)s)"
        return super()._format_action(action)


class Parser(argparse.ArgumentParser):
    """The parser of `swarmform` and of every subcommand (add_subparsers(parser_class=Parser): the
    rooms' options get it too)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


def _threads(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}: must be >= 1")
    return n


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="swarmform", description=__doc__.splitlines()[0],
                epilog="example: swarmform demo   (the whole chain in a minute; then `swarmform CMD -h`)")
    ap.add_argument("--version", action=_Version, help="print the installed version and exit")
    subparsers = {"": ap.add_subparsers(dest="command", required=True, parser_class=Parser)}
    parsers = {}
    for c in COMMANDS:
        parent, _, name = c.name.rpartition(" ")
        if parent not in subparsers:  # `firmware build`: firmware's own subcommands
            subparsers[parent] = parsers[parent].add_subparsers(dest=f"{parent}_command", required=True)
        p = parsers[c.name] = subparsers[parent].add_parser(name, help=c.help, epilog=f"example: {c.example}")
        if c.add_arguments:
            c.add_arguments(p)
        if c.threaded:
            p.add_argument("--threads", type=_threads, default=1,
                           help="torch threads: these are small batches, where more threads only add waiting")
    return ap


def command_of(args) -> Command:
    """The (innermost) subcommand the parsed args name."""
    inner = getattr(args, f"{args.command}_command", None)
    return BY_NAME[f"{args.command} {inner}" if inner else args.command]


def _precheck(command: Command, args) -> None:
    """The input errors that need only the shape parser (numpy), reported before torch or zenoh load."""
    from pathlib import Path

    from swarmform.hil_sim.templates import load_shape_file, resolve

    for spec, n in command.shapes(args) if command.shapes else ():
        if n is not None:
            resolve(spec, n)
        elif spec.endswith(".json") or Path(spec).exists():
            load_shape_file(spec)  # eval without --n: the team size comes from the model
        elif spec != "all":
            resolve(spec, 3)  # the name only


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.command_line = " ".join(["swarmform", *argv])  # as typed: quant-aware records it in its model
    command = command_of(args)
    try:
        _precheck(command, args)
        if command.threaded:
            import torch

            torch.set_num_threads(args.threads)
        module, _, function = command.handler.partition(":")
        return getattr(importlib.import_module(module), function)(args)
    except InputError as exc:
        print(f"swarmform {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
