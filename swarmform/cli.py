"""The `swarmform` command: one door, each subcommand handled by the room that owns it.

Rooms are imported only when their subcommand runs, so `runtime` never loads `trainer` and a
machine without a toolchain can still run the commands that do not need one.
"""

from __future__ import annotations

import argparse
import sys

from swarmform.hil_sim.errors import InputError


def _add_eval_args(p: argparse.ArgumentParser, n_default: int | None = 10) -> None:
    p.add_argument("--n", type=int, default=n_default,
                   help="team size (any N >= 3)" if n_default else "team size (default: the model's)")
    p.add_argument("--shape", default="all",
                   help="triangular|hexagonal|circular|rectangular|all, or a JSON shape file")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--episodes", type=int, default=None, help="per seed (default: BENCHMARK's)")
    p.add_argument("--horizon", type=int, default=None, help="steps (default: BENCHMARK's)")
    p.add_argument("--noise", type=float, nargs=3, metavar=("RANGE_M", "BEARING_RAD", "HEADING_RAD"),
                   default=None, help="Gaussian sensing noise (off by default)")
    p.add_argument("--json", default=None, help="write the table as JSON")
    p.add_argument("--plot", default=None, help="draw final configurations to this PNG")
    p.add_argument("--dump-final", default=None, help="write final positions, one JSON line per shape")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="swarmform", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("teacher", help="run the BENCHMARK protocol with the spring teacher")
    _add_eval_args(p)
    p.add_argument("--variant", default="thesis", choices=["thesis", "weighted"],
                   help="thesis: eqs. 3.4-3.8 exactly; weighted: springs scaled by (d/D)^2")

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

    p = sub.add_parser("eval", help="run the BENCHMARK protocol with a trained model")
    p.add_argument("--model", required=True)
    _add_eval_args(p, n_default=None)
    p.add_argument("--card", default=None, help="write a Markdown model card with the measured table")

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
    p.add_argument("--force", action="store_true", help="overwrite a folder holding another model")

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
    p.add_argument("--target", required=True, choices=["host", "qemu-m3", "rp2040", "rp2350", "esp32c3"],
                   help="host/qemu-m3: the port program/image; boards: a static library of the core")
    p.add_argument("--policy", required=True, help="a `swarmform export` folder")
    p.add_argument("--out", required=True, help="output folder")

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
    p.add_argument("--baud", type=int, default=115200)
    p.add_argument("--layer-timeout-ms", type=int, default=5000,
                   help="the run's layer timeout (the board keeps its own; default 5000)")
    p.add_argument("--hello-timeout", type=float, default=3.0,
                   help="seconds to wait for the board's HELLO after the port opens (default 3)")
    from swarmform.demo import add_parser as add_demo_parser
    from swarmform.runtime.commands import add_parsers as add_runtime_parsers

    add_runtime_parsers(sub)
    add_demo_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "teacher":
            from swarmform.trainer.commands import cmd_teacher
            return cmd_teacher(args)
        if args.command in ("train", "eval", "plot"):
            from swarmform.trainer import commands
            return getattr(commands, f"cmd_{args.command}")(args)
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
        if args.command in ("run", "board"):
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
