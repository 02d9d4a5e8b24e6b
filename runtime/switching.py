"""Formation switching in a run: the SHAPE command into one board, and what the world measures of it.

`swarmform run --switch triangular@0,circular@200,my.json@400` starts every episode on the first
shape and tells the swarm to switch at ticks 200 and 400.  The world holds no switch for the boards:
at tick `at - lead` it hands the new shape's SHAPE frames (firmware/PROTOCOL.md) to one board, the
entry robot, as a serial console on a real robot would; the boards' own flood (firmware/core/shape.c)
carries it to the others and each switches at tick label `at`.  The world only changes what it
*scores* against at `at`, and measures, from the shape epoch every layer-0 message carries, the tick
each board switched at, and the steps from the command to succ@0.25d on the new shape.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swarmform.hil_sim.scoring import SUCCESS_D, score_episode
from swarmform.hil_sim.switching import lead_for
from swarmform.hil_sim.templates import ShapeError, Template, resolve
from swarmform.spec import protocol as P
from swarmform.spec.errors import InputError

CHECK_EVERY = 10  # ticks between the world's scorings after a switch, until succ@0.25d
WATCH_TICKS = 60  # ticks after a switch the world reads boards' epochs for (a late board included)


class SwitchSpecError(InputError):
    """A --switch value that cannot be used; names the item at fault."""


@dataclass(frozen=True)
class Switch:
    at: int  # tick label from which the swarm holds `template`
    template: Template


def parse_switch(spec: str, n: int, lead: int | None = None) -> tuple[Template, list[Switch]]:
    """'shape@0,shape@T1,...' -> (the starting shape, the switches), shapes as --shape takes them
    (a builtin name or a JSON file, N points); switches at least lead + 1 ticks apart (default
    lead_for(n))."""
    lead = lead_for(n) if lead is None else lead
    items = [s.strip() for s in spec.split(",") if s.strip()]
    if not items:
        raise SwitchSpecError(f"--switch {spec!r}: expected SHAPE@0,SHAPE@TICK,... (e.g. "
                              "triangular@0,circular@200)")
    out: list[tuple[int, Template]] = []
    for item in items:
        name, sep, tick = item.rpartition("@")
        if not sep or not name:
            raise SwitchSpecError(f"--switch: {item!r} is not SHAPE@TICK")
        try:
            at = int(tick)
        except ValueError:
            raise SwitchSpecError(f"--switch: {item!r}: the tick {tick!r} is not a whole number") from None
        try:
            shapes = resolve(name, n)
        except ShapeError as exc:
            raise SwitchSpecError(f"--switch: {item!r}: {exc}") from None
        if len(shapes) != 1:
            raise SwitchSpecError(f"--switch: {item!r}: one shape per switch ('all' is several)")
        out.append((at, shapes[0]))
    if out[0][0] != 0:
        raise SwitchSpecError(f"--switch: the first item {items[0]!r} is the starting shape: write it @0")
    for (a, _), (b, _), item in zip(out, out[1:], items[1:], strict=False):
        if b < a + lead + 1:
            raise SwitchSpecError(f"--switch: {item!r}: a switch comes at least {lead + 1} ticks after "
                                  f"the last one (the command goes out {lead} ticks ahead)")
    if len(out) - 1 > 255:
        raise SwitchSpecError("--switch: at most 255 switches per episode (the epoch is a byte)")
    return out[0][1], [Switch(at, t) for at, t in out[1:]]


def shape_frames(template: Template, epoch: int, at: int, tick: int) -> list[bytes]:
    """The SHAPE frames of `template` (PROTO_SHAPE_CHUNK points each), from a console at `tick`."""
    return points_frames(template.points, epoch, at, tick)


def points_frames(points, epoch: int, at: int, tick: int) -> list[bytes]:
    """The SHAPE frames of a shape's (N, 2) points by slot, from a console at `tick` (the start
    shape of a handshake episode is epoch 0, runtime/handshake_relay.py)."""
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    return [P.encode("SHAPE", {"tick": tick, "sender": P.CONSOLE, "epoch": epoch & 0xFF, "at": at,
                               "team_size": n, "first": first,
                               "pt": [[float(x), float(y)] for x, y in pts[first:first + P.SHAPE_CHUNK]]})
            for first in range(0, n, P.SHAPE_CHUNK)]


def message_epoch(wire: bytes) -> int | None:
    """The shape epoch a layer-0 NEIGHBOUR_MSG carries (its `shape` field), None for another frame
    or one that does not decode."""
    try:
        name, v = P.decode(wire)
        if name != "NEIGHBOUR_MSG" or v["layer"] != 0:
            return None
        return P.decode_message(0, bytes(v["payload"]))["shape"]
    except P.ProtocolError:
        return None


@dataclass
class Switcher:
    """One episode's switches, on the world's side: what to hand the entry board when, what to score
    against from which tick, and what the boards did."""

    server: object  # hil_sim.server.EpisodeServer
    switches: list[Switch]
    entry: int = 0  # the robot index the command enters at
    lead: int | None = None  # ticks the command goes out before the switch (default lead_for(N))
    reports: list[dict] = field(default_factory=list)

    def __post_init__(self):
        self.lead = lead_for(self.server.n) if self.lead is None else self.lead
        self.reports = [{"shape": s.template.name, "at": s.at, "command_tick": max(0, s.at - self.lead),
                         "entry": self.entry, "switched": {}, "reached": None} for s in self.switches]
        self._scoring: int | None = None  # the switch whose success the world still waits for

    @property
    def active(self) -> bool:
        return bool(self.switches)

    def commands(self, tick: int) -> list[bytes]:
        """The SHAPE frames the entry board gets at `tick` (before that tick's SENSE)."""
        out = []
        for k, s in enumerate(self.switches):
            if self.reports[k]["command_tick"] == tick:
                out += shape_frames(s.template, k + 1, s.at, tick)
        return out

    def begin(self, tick: int) -> None:
        """The world's side of tick `tick`: from a switch's tick on, it scores the new shape."""
        for k, s in enumerate(self.switches):
            if s.at == tick:
                self.server.switch_shape(s.template)
                self._scoring = k

    def watching(self, tick: int) -> bool:
        """Whether the world reads the boards' epochs at `tick` (around a switch only: it costs a decode
        per layer-0 message); never in an episode without switches."""
        return any(r["command_tick"] <= tick <= r["at"] + WATCH_TICKS for r in self.reports)

    def heard(self, i: int, tick: int, wire: bytes) -> None:
        """Board i's layer-0 message of `tick`: the first tick it carries an epoch is when i switched."""
        epoch = message_epoch(wire)
        if epoch is None:
            return
        for k, r in enumerate(self.reports):
            if epoch == (k + 1) & 0xFF and i not in r["switched"]:
                r["switched"][i] = tick

    def after_step(self, tick: int) -> None:
        """After the world stepped tick `tick`: every CHECK_EVERY ticks after a switch, score until
        succ@0.25d."""
        k = self._scoring
        if k is None:
            return
        since = tick + 1 - self.switches[k].at
        if since % CHECK_EVERY and not self.server.done:
            return
        final = self.server.positions()
        md = score_episode(final, self.server.template.points, self.server.world.cfg.d).match_d
        if md < SUCCESS_D:
            self.reports[k]["reached"] = since
            self._scoring = None

    def finish(self, n_boards: int) -> list[dict]:
        for r in self.reports:
            ticks = list(r["switched"].values())
            r["boards_switched"] = len(ticks)
            r["boards"] = n_boards
            r["late_max"] = (max(ticks) - r["at"]) if ticks else None
            r["switched"] = {str(i): t for i, t in sorted(r["switched"].items())}
        return self.reports


def describe(reports: list[dict]) -> str:
    """One line per switch of an episode, for a run's summary."""
    out = []
    for r in reports:
        reached = "not within the episode" if r["reached"] is None else f"in {r['reached']} ticks"
        late = "" if r["late_max"] is None else f", the last {r['late_max']} ticks after it"
        out.append(f"switch to {r['shape']} at tick {r['at']} (command into board {r['entry']} at tick "
                   f"{r['command_tick']}): {r['boards_switched']}/{r['boards']} boards switched{late}; "
                   f"succ@0.25d {reached}")
    return "\n".join(out)

