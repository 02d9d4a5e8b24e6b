"""The `swarmform` command: one door, each subcommand handled by the room that owns it.

Rooms are imported only when their subcommand runs, so `runtime` never loads `trainer` and a
machine without a toolchain can still run the commands that do not need one.  Building the parser
imports nothing heavy (no torch, numpy, zenoh or onnx; tests/test_first_hour_cli.py holds it to
that): help, argument errors and shape-file errors come back at once.
"""

from __future__ import annotations

import argparse
import copy
import sys

from swarmform.hil_sim.errors import InputError

# One example per subcommand, shown at the end of its --help.
EXAMPLES = {
    "teacher": "swarmform teacher --n 10 --shape all --seeds 5",
    "train": "swarmform train --n 10 --shapes all --out runs/n10",
    "eval": "swarmform eval --model models/n10.pt --shape hexagonal --plot finals.png",
    "plot": "swarmform plot runs/n10",
    "robustness": "swarmform robustness --model models/n10.pt --seeds 5",
    "score": "swarmform score finals.jsonl",
    "export": "swarmform export --model models/n10.pt --quant int8 --target rp2040 --out n10_int8",
    "quant-aware": "swarmform quant-aware --model models/n10.pt --out runs/qat_n10",
    "verify": "swarmform verify n10_int8 --json parity.json",
    "firmware": "swarmform firmware build --target host --policy n10_int8 --out fw_host",
    "firmware build": "swarmform firmware build --target pico --link usb --policy n10_int8 --out fw_pico",
    "flash": "swarmform flash --board rp2040 --image fw_pico/swarmform_pico.uf2 --port /media/$USER/RPI-RP2",
    "bridge": "swarmform bridge --port /dev/ttyUSB0 --id 3 --connect tcp/10.0.0.2:7447",
    "run": "swarmform run --boards 10 --model n10_int8 --shape circular --loss 0.1",
    "board": "swarmform board --id 5-9 --connect tcp/127.0.0.1:7447 --model n10_int8",
    "router": "swarmform router --listen tcp/0.0.0.0:7448 --connect tcp/192.168.1.5:7447",
    "demo": "swarmform demo --out demo_out",
    "replay": "swarmform replay demo_out/demo_log.jsonl --shape circular --out circular.gif",
}
# Subcommands that run small batches of torch work: one torch thread unless --threads says more.
THREADED = ("teacher", "eval", "export", "verify", "run", "demo", "robustness")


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


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's help ends with its default, unless the help already names it, the option is
    required, a flag, or has no default (None: off/unset); an option without help text gets the
    default alone.  Epilogs (the examples) keep their lines."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("%(default)" in text or "default" in text.lower() or action.required
                or action.default in (None, argparse.SUPPRESS) or action.nargs == 0
                or not action.option_strings):
            return text
        return f"{text} (default: %(default)s)".strip()

    def _format_action(self, action):
        if action.help is None and self._get_help_string(action):  # no help text: the default alone
            action = copy.copy(action)
            action.help = "(default: %(default)s)"
        return super()._format_action(action)


class Parser(argparse.ArgumentParser):
    """The parser of `swarmform` and of every subcommand (add_subparsers(parser_class=Parser): the
    rooms' own add_parsers get it too)."""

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


def _add_eval_args(p: argparse.ArgumentParser, n_default: int | None = 10) -> None:
    p.add_argument("--n", type=int, default=n_default,
                   help="team size (any N >= 3)" if n_default else "team size (default: the model's)")
    p.add_argument("--shape", default="all",
                   help="triangular|hexagonal|circular|rectangular|all, or a JSON shape file")
    p.add_argument("--seeds", type=int, default=None, help="seeds per shape (default: BENCHMARK's, "
                   "5, or 2 from N = 100 on)")
    p.add_argument("--episodes", type=int, default=None, help="per seed (default: BENCHMARK's)")
    p.add_argument("--horizon", type=int, default=None, help="steps (default: BENCHMARK's)")
    p.add_argument("--noise", type=float, nargs=3, metavar=("RANGE_M", "BEARING_RAD", "HEADING_RAD"),
                   default=None, help="Gaussian sensing noise (off by default)")
    p.add_argument("--json", default=None, help="write the table as JSON")
    p.add_argument("--plot", default=None, help="draw final configurations to this PNG")
    p.add_argument("--dump-final", default=None, help="write final positions, one JSON line per shape")


def _add_radio_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--loss", type=float, default=None,
                   help="radio: loss probability per message and receiver (any radio flag turns the "
                        "radio on: boards use cached copies of late or lost messages, hil_sim.radio)")
    p.add_argument("--latency", type=int, default=None, help="radio latency, ticks")
    p.add_argument("--jitter", type=int, default=None, help="radio: extra latency uniform in 0..JITTER ticks")
    p.add_argument("--free-clocks", action="store_true",
                   help="radio: boards on free-running clocks (random phase, +-2%% drift)")


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="swarmform", description=__doc__.splitlines()[0],
                epilog="example: swarmform demo   (the whole chain in a minute; then `swarmform CMD -h`)")
    ap.add_argument("--version", action=_Version, help="print the installed version and exit")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=Parser)

    p = sub.add_parser("teacher", help="run the BENCHMARK protocol with the spring teacher")
    _add_eval_args(p)
    p.add_argument("--variant", default="thesis", choices=["thesis", "weighted", "frame"],
                   help="thesis: eqs. 3.4-3.8 exactly; weighted: springs scaled by (d/D)^2; frame: the "
                   "boards agree on the template's frame and trade slots with neighbours, then drive "
                   "to their slot's point (trainer/frame.py)")
    _add_radio_args(p)  # the frame teacher's boards talk over it; the spring teachers read no messages

    p = sub.add_parser("train", help="DAgger behaviour cloning, then MAPPO with a frozen-BC anchor")
    p.add_argument("--n", type=int, required=True)
    p.add_argument("--shapes", default="all", help="comma-separated shapes or JSON files, or 'all'")
    p.add_argument("--out", required=True, help="run folder (logs, checkpoints)")
    p.add_argument("--stage", default="all", choices=["bc", "ppo", "all"])
    p.add_argument("--resume", action="store_true", help="continue from the folder's last checkpoint")
    p.add_argument("--bc-iterations", type=int, default=None)
    p.add_argument("--ppo-iterations", type=int, default=None)
    p.add_argument("--envs", type=int, default=None, help="parallel episodes per rollout")
    p.add_argument("--horizon", type=int, default=None, help="rollout length (default: BENCHMARK's)")
    p.add_argument("--eval-episodes", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--radio", default=None, choices=["off", "random"],
                   help="BC rollouts: every message fresh (off, default), or each episode its own radio "
                        "(loss, latency, jitter, clock phases) and every other rollout noisy sensing")
    p.add_argument("--init", default=None, help="BC starts from this model file (fine-tuning)")
    p.add_argument("--random-shapes", type=float, default=None, metavar="FRACTION",
                   help="BC: this fraction of each rollout's episodes on fresh random achiral shapes "
                        "(hil_sim/templates.py random_achiral), the rest on --shapes")
    p.add_argument("--switch", action="store_true",
                   help="BC: every episode is told another shape halfway through (formation switching)")
    p.add_argument("--safety", default=None, choices=["on", "off"],
                   help="BC: the world executes the safety layer's filtered actions (trainer/safety.py); "
                        "validation too")
    p.add_argument("--lr", type=float, default=None, help="BC learning rate (default 1e-3)")
    p.add_argument("--beta-warmup", type=int, default=None,
                   help="BC iterations over which the teacher's share goes 1 -> 0 (0: the actor drives)")

    p = sub.add_parser("eval", help="run the BENCHMARK protocol with a trained model")
    p.add_argument("--model", required=True)
    _add_eval_args(p, n_default=None)
    p.add_argument("--card", default=None, help="write a Markdown model card with the measured table")
    p.add_argument("--safety", default="off", choices=["on", "off"],
                   help="on: the boards' safety layer filters every action of the model and of the "
                        "teacher (trainer/safety.py, the batched form of firmware/core/safety.c; `swarmform "
                        "run` has it on by default); off (the benchmark's default): the policy as trained")
    _add_radio_args(p)

    p = sub.add_parser("robustness", help="the BENCHMARK protocol under radio and sensing faults")
    p.add_argument("--model", required=True)
    p.add_argument("--compare", nargs="*", default=None, help="more model files, side by side")
    p.add_argument("--n", type=int, default=None, help="team size (default: the model's)")
    p.add_argument("--shape", default="all", help="comma-separated shapes or JSON files, or 'all'")
    p.add_argument("--cases", default=None, help="comma-separated case names (default: every case)")
    p.add_argument("--refuse-late", action="store_true",
                   help="also the first model under the rule before contract v2 (a message not in by "
                        "its own tick's deadline is refused): what the message cache buys")
    p.add_argument("--seeds", type=int, default=5, help="seeds per shape")
    p.add_argument("--episodes", type=int, default=None, help="per seed (default: BENCHMARK's)")
    p.add_argument("--horizon", type=int, default=None, help="steps (default: BENCHMARK's)")
    p.add_argument("--json", default=None, help="write every row (and per-shape metrics) as JSON")
    p.add_argument("--runtime", default=None, metavar="EXPORT_DIR",
                   help="also run every case through `swarmform run` with native boards of this export")
    p.add_argument("--runtime-episodes", type=int, default=1, help="--runtime: episodes per shape")
    p.add_argument("--runtime-only", action="store_true", help="--runtime rows only (no batched rows)")

    p = sub.add_parser("plot", help="draw a run folder's training curves to PNG")
    p.add_argument("run")
    p.add_argument("--out", default=None, help="PNG path (default: RUN/curves.png)")

    p = sub.add_parser("score", help="re-score a --dump-final file")
    p.add_argument("dump")
    p.add_argument("--json", default=None)

    p = sub.add_parser("export", help="compile a model into policy_model.{h,c}, ONNX and a manifest")
    p.add_argument("--model", required=True, help="a model file written by `swarmform train`")
    p.add_argument("--quant", required=True, choices=["f32", "w8a32", "int8"],
                   help="f32: float; w8a32: int8 weights, float activations; int8: integer only")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--target", default="host", choices=["host", "rp2040", "rp2350", "esp32", "esp32c3"],
                   help="checks the model against this board's flash and RAM budget")
    p.add_argument("--calib", type=int, default=32,
                   help="closed-loop episodes whose activation ranges calibrate int8 (default 32)")
    p.add_argument("--force", action="store_true",
                   help="overwrite a folder holding another export (another model, scheme or target) "
                        "or files that are no part of an export")

    # listed here; its options are export.quant_aware's (one per QATConfig field) and that module
    # imports torch, so main() hands the command to its own parser (`swarmform quant-aware --help`)
    sub.add_parser("quant-aware", add_help=False,
                   help="fine-tune a model onto the int8 export grid (QAT): exporting it then loses "
                   "nothing to weight rounding")
    p = sub.add_parser("verify", help="parity report of an export folder; exit 1 if a bound breaks")
    p.add_argument("dir")
    p.add_argument("--seeds", type=int, default=5, help="closed loop: seeds per shape")
    p.add_argument("--episodes", type=int, default=None, help="closed loop: per seed (BENCHMARK's)")
    p.add_argument("--horizon", type=int, default=None, help="closed loop: steps (BENCHMARK's)")
    p.add_argument("--parity-episodes", type=int, default=8,
                   help="held-out rollout episodes whose ticks feed the parity checks")
    p.add_argument("--skip-closed-loop", action="store_true")
    p.add_argument("--json", default=None, help="write the report as JSON")

    p = sub.add_parser("firmware", help="build the board firmware for a target")
    fw = p.add_subparsers(dest="firmware_command", required=True)
    p = fw.add_parser("build", help="core + exported policy (+ port) for one target; prints sizes")
    p.add_argument("--target", required=True,
                   choices=["host", "qemu-m3", "qemu-rv32", "rp2040", "rp2350", "esp32c3", "pico", "pico2"],
                   help="host/qemu-m3/qemu-rv32: the port program/image; rp2040/rp2350/esp32c3: a static "
                        "library of the core; pico/pico2: the Pico SDK app (.elf, .bin, .uf2)")
    p.add_argument("--policy", required=True, help="a `swarmform export` folder")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--link", default=None, choices=["usb", "uart"],
                   help="pico/pico2: the host link, USB CDC or UART0 on GP0/GP1 (default usb)")
    p.add_argument("--sdk", default=None,
                   help="pico/pico2: a Pico SDK folder or pico-sdk .tar.gz (default PICO_SDK_PATH, "
                        "else pico-sdk-*.tar.gz in $SWARMFORM_DEPS or ../shared/deps)")
    p.add_argument("--core", type=int, default=None, choices=[0, 1],
                   help="pico/pico2: the core the port loop runs on (default 1; 0 for one-core emulators)")

    p = sub.add_parser("flash", help="check an image is for a board, then write it (esptool / UF2 drive)")
    p.add_argument("--board", required=True, choices=["esp32", "esp32c3", "rp2040", "rp2350"])
    p.add_argument("--port", default=None,
                   help="serial port (ESP32: required), or a Pico's mounted BOOTSEL drive folder")
    p.add_argument("--image", required=True, help=".bin, ESP-IDF build folder, or .uf2")
    p.add_argument("--baud", type=int, default=460800, help="esptool baud rate (default 460800)")
    p.add_argument("--offset", default=None, help="ESP32: flash offset (default: 0x10000 app, 0x0 merged)")
    p.add_argument("--dry-run", action="store_true", help="print the commands/copies; run nothing")

    p = sub.add_parser("bridge", help="join a board on a serial port to a run as board --id")
    p.add_argument("--port", required=True, help="serial device of the board (or a pty)")
    p.add_argument("--id", type=int, required=True, help="the board's robot index in the run, 0..N-1")
    p.add_argument("--connect", required=True, help="the run's Zenoh endpoint, e.g. tcp/10.0.0.2:7447")
    p.add_argument("--run", default="default", help="run name (the key prefix swarmform/<run>/)")
    p.add_argument("--baud", type=int, default=None,
                   help="serial rate (default: the ports' UART0 rate, runtime/link.py: 921600; USB CDC "
                        "ignores it)")
    p.add_argument("--layer-timeout-ms", type=int, default=5000,
                   help="the run's layer timeout (the board keeps its own; default 5000)")
    p.add_argument("--hello-timeout", type=float, default=3.0,
                   help="seconds to wait for the board's HELLO after the port opens (default 3)")
    from swarmform.demo import add_parser as add_demo_parser
    from swarmform.hil_sim.replay import add_parser as add_replay_parser
    from swarmform.runtime.commands import add_parsers as add_runtime_parsers

    add_runtime_parsers(sub)
    add_demo_parser(sub)
    add_replay_parser(sub)
    for name in THREADED:
        sub.choices[name].add_argument(
            "--threads", type=_threads, default=1,
            help="torch threads: these are small batches, where more threads only add waiting")
    for name, example in EXAMPLES.items():
        cmd, _, inner = name.partition(" ")
        parser = sub.choices[cmd]
        if inner:
            nested = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
            parser = nested.choices[inner]
        parser.epilog = f"example: {example}"
    return ap


def _precheck(args) -> None:
    """The input errors that need only the shape parser (numpy), reported before torch or zenoh load."""
    from pathlib import Path

    from swarmform.hil_sim.templates import load_shape_file, resolve

    def check(spec: str, n: int | None) -> None:
        if n is not None:
            resolve(spec, n)
        elif spec.endswith(".json") or Path(spec).exists():
            load_shape_file(spec)  # eval without --n: the team size comes from the model
        elif spec != "all":
            resolve(spec, 3)  # the name only

    if args.command in ("teacher", "eval"):
        check(args.shape, args.n)
    elif args.command == "train":
        for part in args.shapes.split(","):
            check(part.strip(), args.n)
    elif args.command == "run":
        check(args.shape, args.boards)


def _set_threads(args) -> None:
    if args.command in THREADED:
        import torch

        torch.set_num_threads(args.threads)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["quant-aware"]:  # its own parser (above), --help included
        from swarmform.export.quant_aware import main as qat_main
        return qat_main(argv[1:], prog="swarmform quant-aware")
    args = build_parser().parse_args(argv)
    try:
        _precheck(args)
        _set_threads(args)
        if args.command == "teacher":
            from swarmform.trainer.commands import cmd_teacher
            return cmd_teacher(args)
        if args.command == "robustness":
            from swarmform.robustness import cmd_robustness
            return cmd_robustness(args)
        if args.command in ("train", "eval", "plot"):
            from swarmform.trainer import commands
            return getattr(commands, f"cmd_{args.command.replace('-', '_')}")(args)
        if args.command == "score":
            from swarmform.hil_sim.commands import cmd_score
            return cmd_score(args)
        if args.command in ("export", "verify"):
            from swarmform.export import commands as export_commands
            return getattr(export_commands, f"cmd_{args.command}")(args)
        if args.command == "firmware":
            from swarmform.toolchain.firmware_build import cmd_firmware
            return cmd_firmware(args)
        if args.command == "demo":
            from swarmform.demo import cmd_demo
            return cmd_demo(args)
        if args.command == "replay":
            from swarmform.hil_sim.replay import cmd_replay
            return cmd_replay(args)
        if args.command in ("run", "board", "router"):
            from swarmform.runtime.commands import dispatch
            return dispatch(args)
        if args.command == "flash":
            from swarmform.toolchain.flash import cmd_flash
            return cmd_flash(args)
        if args.command == "bridge":
            from swarmform.runtime.bridge import cmd_bridge
            return cmd_bridge(args)
    except InputError as exc:
        print(f"swarmform {args.command}: error: {exc}", file=sys.stderr)
        return 2
    raise AssertionError(args.command)  # pragma: no cover


if __name__ == "__main__":
    sys.exit(main())
