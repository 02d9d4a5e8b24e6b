"""Command handlers of the runtime room: `swarmform run`, `board` and `router`; the options of those
and of `bridge` (runtime/bridge.py), which load nothing heavy."""

from __future__ import annotations

from pathlib import Path

from swarmform.hil_sim.options import add_channel_argument
from swarmform.spec.errors import InputError
from swarmform.spec.link_timing import CLOCK_SYNC, FREE_SUBSTEPS

# Only the parsers are built when `swarmform` starts; zenoh, the engines and the world load when a
# runtime command runs.
BACKENDS = ("native", "onnx", "torch")  # runtime/engine.py


def _model_for(backend: str, model: str) -> Path:
    p = Path(model)
    if not p.exists():
        raise InputError(f"{model}: no such file or folder (--model takes a `swarmform export` folder, "
                         "or for --backend torch a model file)")
    if p.is_file() and backend != "torch":
        raise InputError(f"{model}: --backend {backend} runs an exported policy; export it first "
                         f"(swarmform export --model {model} --quant f32 --out DIR) and pass DIR")
    return p


def frame_bytes(backend: str, model: Path) -> tuple[int, int]:
    """The two NEIGHBOUR_MSG frames' wire bytes the run's boards send: a native board an export's
    messages (Q16 for int8), a torch or onnx board float ones (its stages are the host's)."""
    from swarmform.spec.link_timing import message_wire_bytes

    if backend == "torch" and model.is_file():
        from swarmform.trainer.checkpoint import load_model

        hidden, elem = load_model(model)[0].hidden, 4
    else:
        import json

        try:
            m = json.loads((model / "manifest.json").read_text())
            hidden = int(m["dims"]["hidden"])
            m0 = m["messages"]["m0"]
            elem = int(m0["bytes"]) // int(m0["len"]) if backend == "native" else 4
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{model / 'manifest.json'}: no message sizes for --channel ({exc})") from None
    return message_wire_bytes(0, hidden, elem), message_wire_bytes(1, hidden, elem)


def _noise(values):
    from swarmform.spec.world import SensorNoise

    if not values:
        return None
    if len(values) == 1:  # one sigma: range noise in metres only
        return SensorNoise(range_std=values[0])
    if len(values) == 3:
        return SensorNoise(*values)
    raise InputError(f"--noise takes 1 (range, m) or 3 (range m, bearing rad, heading rad) values, "
                     f"got {len(values)}")


def spec_from_args(args):
    from swarmform.hil_sim.server import RadioConfig
    from swarmform.hil_sim.templates import resolve

    from .run import RunSpec

    switches = []
    if getattr(args, "switch", None):
        from .switching import parse_switch

        if args.shape != "all":
            raise InputError(f"--shape {args.shape} --switch {args.switch}: --switch names the starting "
                             "shape itself (its first item, @0); drop --shape")
        start, switches = parse_switch(args.switch, args.boards)
        templates = [start]
    else:
        templates = resolve(args.shape, args.boards)
    channel = getattr(args, "channel", "ideal")
    try:
        radio = RadioConfig(args.loss, args.latency, args.jitter, channel=channel,
                            **({"wire_bytes": frame_bytes(args.backend, Path(args.model))}
                               if channel != "ideal" else {}))
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if channel != "ideal" and _mode(args) != "lockstep":
        raise InputError(f"--channel {channel}: the shared channel is modelled for lockstep runs (every "
                         "board ticks at once); drop --realtime / --clock free, or use --channel ideal")
    external = tuple(board_ids(args.external, "--external")) if args.external else ()
    mode = _mode(args)
    # RunSpec checks every limit (runtime/run.py check_limits) before anything starts
    return RunSpec(n=args.boards, templates=templates, model=_model_for(args.backend, args.model),
                   backend=args.backend, mode=mode, rate=args.rate, radio=radio,
                   noise=_noise(args.noise),
                   episodes=args.episodes, seed=args.seed, horizon=args.horizon, connect=args.connect,
                   listen=args.listen, external=external, workers=args.workers,
                   emulate=_emulate(getattr(args, "emulate", None)),
                   deadline_s=args.deadline, run=args.run, join_timeout_s=args.join_timeout,
                   switches=switches, safety=getattr(args, "safety", "on") == "on",
                   clock_sync=getattr(args, "clock_sync", CLOCK_SYNC),
                   substeps=getattr(args, "substeps", FREE_SUBSTEPS))


def _mode(args) -> str:
    """--clock free is its own mode (every board on its own clock); otherwise --mode's."""
    if getattr(args, "clock", "world") == "free":
        if args.mode is not None:
            raise InputError(f"--clock free --mode {args.mode}: a free-running run has neither lockstep "
                             "nor realtime ticks (the boards keep their own); drop --mode")
        return "free"
    return args.mode or "lockstep"


def _emulate(text):
    from .emulated import parse_emulate

    return parse_emulate(text)


def _total(episodes: list[dict], key: str) -> int | None:
    """A count summed over episodes; None if an episode could not count it."""
    values = [e.get(key) for e in episodes]
    return None if any(v is None for v in values) else sum(values)


def summary(spec, rr) -> str:
    """The run's last line: timing, then every count of what went wrong, then every fault and
    noise setting, so a run whose messages all arrived late cannot read as a clean one."""
    eps = rr.episodes
    rejected: dict[str, int] = {}
    for e in eps:
        for code, k in e.get("rejected", {}).items():
            rejected[code] = rejected.get(code, 0) + k
    n_rejected = sum(rejected.values())
    by_code = f" ({', '.join(f'{c} {k}' for c, k in rejected.items())})" if rejected else ""
    ignored = _total(eps, "ignored")
    slots = [e["slots_ok"] for e in eps if e["slots_ok"] is not None]
    died = [d for e in eps for d in e["died"]]
    noise = spec.noise
    sensing = (f"sensing noise range {noise.range_std} m, bearing {noise.bearing_std} rad, heading "
               f"{noise.heading_std} rad" if noise is not None and noise.enabled else "sensing noise off")
    from .run import team_label

    sensing += _safety(spec, eps)
    if spec.mode == "free":
        return _free_summary(spec, rr, n_rejected, by_code, ignored, sensing, slots, died)
    return (f"{spec.mode}, {team_label(spec)}: {rr.ticks} ticks in {rr.wall_s:.1f} s "
            f"({rr.ticks / max(rr.wall_s, 1e-9):.1f} ticks/s); deadline misses {_total(eps, 'misses')}; "
            f"messages on time {_total(eps, 'delivered')}, late {_total(eps, 'late')}, "
            f"lost {_total(eps, 'lost')}, stale {_total(eps, 'stale')}; "
            f"rejected by boards {n_rejected}{by_code}; ignored by boards "
            f"{'?' if ignored is None else ignored}; "
            + _faults(spec, sensing, slots, died, rr.episodes))


def _safety(spec, episodes: list[dict]) -> str:
    """The boards' safety layer: on or off, and how many ACTIONs it changed."""
    if not spec.safety:
        return "; safety layer off"
    n = _total(episodes, "filtered")
    return f"; safety layer on ({'?' if n is None else n} ACTIONs filtered)"


def _faults(spec, sensing: str, slots: list, died: list, eps: list) -> str:
    """Both summaries' end: the fault settings, the slot handshake, the boards lost."""
    revised, provisional = (sum(e.get(k, 0) for e in eps) for k in ("slot_revisions", "slots_provisional"))
    repaired = (f" ({revised} claims revised by the handshake, {provisional} left provisional)"
                if revised or provisional else "")
    return (f"radio loss {spec.radio.loss}, latency {spec.radio.latency}, jitter {spec.radio.jitter}; "
            + _channel(spec, eps) + f"{sensing}; "
            + (f"slot handshake correct in {sum(slots)}/{len(slots)} episodes{repaired}" if slots
               else "no slot handshake ran")
            + (f"; boards lost mid-episode {died}" if died else ""))


def _channel(spec, eps: list) -> str:
    """The shared channel's part of the summary: its utilisation and what it did to the frames."""
    if not spec.radio.shared:
        return "channel ideal; "
    from swarmform.hil_sim.benchmark import channel_summary

    c = channel_summary([e.get("channel") or {} for e in eps], spec.n)
    if c is None:
        return f"channel {spec.radio.channel} (no tick ran); "
    return (f"channel {spec.radio.channel}: utilisation {c['utilisation']:.1f} %, per robot and tick "
            f"{c['collided']:.3f} frames collided, {c['unsent']:.3f} never sent, {c['late']:.3f} late, "
            f"{c['queue_dropped']:.3f} dropped at a full queue; ")


def _free_summary(spec, rr, n_rejected, by_code, ignored, sensing, slots, died) -> str:
    """The last line of a free-running run: world steps, what the radio did, the boards' own ticks
    and clocks (each board's `counts` at the end of an episode), and every fault setting."""
    from .run import team_label

    eps = rr.episodes
    ticks = [t for e in eps for t in (e.get("board_ticks") or {}).values() if t is not None]
    clocks = [c for e in eps for c in (e.get("clocks") or {}).values() if c]
    acts = [a for e in eps for a in (e.get("actions") or {}).values()]
    board = (f"board ticks run per episode {min(ticks)}-{max(ticks)} (mean {sum(ticks) / len(ticks):.1f})"
             if ticks else "board ticks run ? (no board reported)")
    if clocks:
        drift = [100 * c["drift"] for c in clocks]
        skipped = sum(c.get("skipped", 0) for c in clocks)
        board += (f"; board clocks drift {min(drift):+.2f}..{max(drift):+.2f} % "
                  f"(up to +-{100 * spec.drift:g} %), random phase, "
                  + (f"phase lock gain {spec.clock_sync:g}" if spec.clock_sync else "no phase lock")
                  + f", {skipped} ticks skipped by late wake-ups")
    overruns = sum(e.get("overruns", 0) for e in eps)
    return (f"free clocks, {team_label(spec)}: {rr.ticks} world steps at {spec.rate:g} Hz in "
            f"{rr.wall_s:.1f} s; {board}; ACTIONs applied {sum(acts)}, steps a robot kept its last ACTION "
            f"{_total(eps, 'misses')}, world steps late {overruns}; "
            f"messages delivered {_total(eps, 'delivered')}, late {_total(eps, 'late')}, "
            f"lost {_total(eps, 'lost')}; rejected by boards {n_rejected}{by_code}; "
            f"ignored by boards {'?' if ignored is None else ignored}; "
            f"layer timeout {spec.layer_timeout_ms} ms; "
            + _faults(spec, sensing, slots, died, rr.episodes))


def report(spec, rr, args) -> None:
    from swarmform.hil_sim.benchmark import write_dump, write_json

    from .run import table, team_label

    print(table(spec, rr))
    if spec.switches:
        from .switching import describe

        for e in rr.episodes:
            print(f"episode {e['episode']}:\n" + describe(e.get("switches") or []))
    print(summary(spec, rr))
    if args.json:
        write_json(args.json, spec.n, rr.results)
    if args.dump_final:
        write_dump(args.dump_final, spec.n, rr.results)
    if args.plot:
        from swarmform.hil_sim.plot import plot_finals

        plot_finals(args.plot, rr.results, per_shape=max(1, min(4, spec.episodes)),
                    title=f"{team_label(spec)} over Zenoh, N = {spec.n}")


def cmd_run(args) -> int:
    from .run import run

    spec = spec_from_args(args)
    rr = run(spec, log_path=args.record)
    report(spec, rr, args)
    return 0


def board_ids(text: str, flag: str = "--id") -> list[int]:
    """Board indices as written: one (3), a list (5,6,7), a range (5-9), or a mix (0-2,7)."""
    from .run import RunSpecError

    out: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            span = range(int(lo), int(hi) + 1) if sep else [int(lo)]
        except ValueError:
            raise RunSpecError(f"{flag} {text}: expected board indices like 3, 0,4,5 or 5-9") from None
        out += span
    if not out or min(out) < 0 or len(set(out)) != len(out):
        raise RunSpecError(f"{flag} {text}: expected distinct board indices 0..N-1")
    return out


def cmd_board(args) -> int:
    """Boards joining a run at --connect from this machine: one Zenoh session (a gateway, gateway_batch.py)
    serving every --id, each board its own engine."""
    from .board import serve
    from .engine import open_engine

    ids = board_ids(args.id)
    model = _model_for(args.backend, args.model)
    if args.backend == "torch":
        import torch

        torch.set_num_threads(1)
    engines = [(i, open_engine(args.backend, model, board_id=i, layer_timeout_ms=args.layer_timeout_ms))
               for i in ids]
    label = f"board {ids[0]}" if len(ids) == 1 else f"boards {args.id}"
    print(f"{label} ({args.backend}) joining run {args.run!r} at {args.connect}", flush=True)
    serve(args.connect, args.run, engines, args.layer_timeout_ms, zenoh_mode=args.zenoh_mode,
          max_s=args.max_s, clock_seed=args.clock_seed, clock_sync=args.clock_sync)
    return 0


def cmd_router(args) -> int:
    """A Zenoh router of this machine's boards: it listens for them and joins the run's router, so
    boards on two machines (or two networks) reach one world."""
    import time

    import zenoh

    from .run import RunSpecError
    from .session_config import config

    try:
        session = zenoh.open(config("router", listen=[args.listen], connect=args.connect or None))
    except zenoh.ZError as exc:
        raise RunSpecError(f"router --listen {args.listen}: {exc}") from None
    print(f"router {session.zid()} listening on {args.listen}"
          + (f", joined to {', '.join(args.connect)}" if args.connect else ""), flush=True)
    end = None if args.max_s is None else time.monotonic() + args.max_s
    try:
        while end is None or time.monotonic() < end:
            time.sleep(0.2 if end is None else max(0.0, min(0.2, end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    return 0


def add_run_arguments(p) -> None:
    p.add_argument("--boards", type=int, required=True, help="team size N")
    p.add_argument("--shape", default="all", help="a builtin shape, 'all', or a JSON shape file")
    p.add_argument("--switch", default=None, metavar="SHAPE@0,SHAPE@TICK,...",
                   help="formation switching: start on the first shape, then tell the swarm to switch at "
                        "each TICK (e.g. triangular@0,circular@200,my_shape.json@400); the SHAPE command "
                        "enters at board 0 20 ticks ahead and spreads by the radio (runtime/switching.py)")
    p.add_argument("--model", required=True, help="a `swarmform export` folder (torch: a model file too)")
    p.add_argument("--backend", default="native", choices=BACKENDS)
    p.add_argument("--mode", default=None, choices=["lockstep", "realtime"],
                   help="ticks of the world's clock: lockstep (default) or realtime")
    p.add_argument("--clock", default="world", choices=["world", "free"],
                   help="free: every board on its own 10 Hz clock (a crystal off by up to +-2 %%, a random "
                        "phase), the world stepping physics on its own and applying each robot's last "
                        "ACTION from the moment it lands; no lockstep barrier, no per-tick deadline")
    _clock_sync_argument(p)
    p.add_argument("--substeps", type=int, default=FREE_SUBSTEPS, metavar="S",
                   help="free-running runs: the world's physics steps a period, so a board senses the world "
                        "as it is at its own tick (1: one step a period, the coarse world)")
    p.add_argument("--rate", type=float, default=10.0,
                   help="tick rate, Hz (realtime; free: the world's steps and the boards' nominal rate)")
    p.add_argument("--loss", type=float, default=0.0, help="radio loss probability per message and receiver")
    p.add_argument("--latency", type=int, default=0, help="radio latency, ticks")
    p.add_argument("--jitter", type=int, default=0, help="extra latency uniform in 0..JITTER ticks")
    add_channel_argument(p)
    p.add_argument("--noise", type=float, nargs="+", default=None, metavar="SIGMA",
                   help="sensing noise: range std (m), or range, bearing, heading std")
    p.add_argument("--episodes", type=int, default=1, help="per shape")
    p.add_argument("--seed", type=int, default=0, help="episodes 0..K-1 of this seed (as swarmform eval)")
    p.add_argument("--horizon", type=int, default=None, help="ticks (default: BENCHMARK's)")
    p.add_argument("--connect", default=None, help="use this router (e.g. tcp/192.168.1.5:7447)")
    p.add_argument("--listen", default=None, help="endpoint of the in-process router (default: a free port)")
    p.add_argument("--external", default=None, help="board indices started elsewhere: 3, 0,4,5 or 5-9")
    p.add_argument("--emulate", default=None, metavar="rp2040[-usb]:I,J",
                   help="boards run here on emulated RP2040s: the Pico SDK image of the (int8) export "
                        "in rp2040js; rp2040: over UART0 at 921600 baud in emulated time, rp2040-usb: "
                        "over USB CDC, full-speed packet timing (runtime/emulated.py)")
    p.add_argument("--workers", type=int, default=None, help="board worker processes (default: cores)")
    p.add_argument("--safety", default="on", choices=["on", "off"],
                   help="the boards' safety layer (firmware/core/safety.h): every ACTION filtered so a robot "
                        "does not drive into a neighbour it senses; off: the policy's raw command")
    p.add_argument("--deadline", type=float, default=10.0, help="lockstep: seconds a tick may wait")
    p.add_argument("--join-timeout", type=float, default=60.0, help="seconds to wait for every board")
    p.add_argument("--run", default="default", help="run name (key prefix swarmform/<run>)")
    p.add_argument("--record", default=None, help="write the world's log, one JSON line per tick")
    p.add_argument("--json", default=None, help="write the table as JSON (as swarmform eval)")
    p.add_argument("--plot", default=None, help="draw final configurations to this PNG")
    p.add_argument("--dump-final", default=None, help="final positions, one JSON line per shape")


def _clock_sync_argument(p) -> None:
    p.add_argument("--clock-sync", type=float, default=CLOCK_SYNC, metavar="GAIN",
                   help="free-running runs: the boards' phase lock, each tick moving its next tick by GAIN "
                        "times the mean offset of the neighbours' layer-0 messages it heard (0: off; "
                        "docs/free-running.md)")


def add_board_arguments(p) -> None:
    p.add_argument("--id", required=True, help="robot index 0..N-1, or several: 5,6,7 or 5-9")
    p.add_argument("--connect", required=True, help="the run's router endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--model", required=True)
    p.add_argument("--backend", default="native", choices=BACKENDS)
    p.add_argument("--run", default="default")
    p.add_argument("--layer-timeout-ms", type=int, default=5000,
                   help="5000: lockstep's; a free-running run (--clock free) wants 25")
    p.add_argument("--clock-seed", type=int, default=0,
                   help="free-running runs: seeds this board's crystal (its drift) with its --id")
    _clock_sync_argument(p)
    p.add_argument("--zenoh-mode", default="client", choices=["client", "peer"])
    p.add_argument("--max-s", type=float, default=None, help="leave after this many seconds")


def add_router_arguments(p) -> None:
    p.add_argument("--listen", required=True,
                   help="where this machine's boards connect, e.g. tcp/0.0.0.0:7448")
    p.add_argument("--connect", action="append", default=[],
                   help="the run's router (repeatable), e.g. tcp/192.168.1.5:7447")
    p.add_argument("--max-s", type=float, default=None, help="leave after this many seconds")




def add_bridge_arguments(p) -> None:
    p.add_argument("--port", required=True, help="serial device of the board (or a pty)")
    p.add_argument("--id", type=int, required=True, help="the board's robot index in the run, 0..N-1")
    p.add_argument("--connect", required=True, help="the run's Zenoh endpoint, e.g. tcp/10.0.0.2:7447")
    p.add_argument("--run", default="default", help="run name (the key prefix swarmform/<run>/)")
    p.add_argument("--baud", type=int, default=None,
                   help="serial rate (default: the ports' UART0 rate, spec/link_timing.py: 921600; USB CDC "
                        "ignores it)")
    p.add_argument("--layer-timeout-ms", type=int, default=5000,
                   help="the run's layer timeout (the board keeps its own; default 5000)")
    p.add_argument("--hello-timeout", type=float, default=3.0,
                   help="seconds to wait for the board's HELLO after the port opens (default 3)")
