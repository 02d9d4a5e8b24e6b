"""Progress of a long job, the same call on a terminal and in a pipe.

On a terminal it is a tqdm bar.  When the stream is not a terminal (a pipe, `nohup`, a CI log) it
writes two lines per stage instead of a bar that would flood the file:

    [model triangular] start: 1,500 steps
    [model triangular] done: 1,500/1,500 steps in 12.3 s (122 steps/s)

Use it as an iterator wrapper or as a context manager:

    for it in progress(range(k), desc="bc", unit="iteration"): ...
    with progress(total=steps, desc="export calibration", unit="step") as bar: bar.update(1)

`SWARMFORM_PROGRESS=off` silences it, `=lines` forces the two-line form, `=bar` forces the bar.
"""

from __future__ import annotations

import os
import sys
import time
from typing import IO

_ENV = "SWARMFORM_PROGRESS"


def _mode(stream, disable: bool) -> str:
    env = os.environ.get(_ENV, "").strip().lower()
    if disable or env in ("off", "0", "no", "none"):
        return "off"
    if env in ("lines", "bar"):
        return env
    isatty = getattr(stream, "isatty", None)
    try:
        return "bar" if isatty is not None and isatty() else "lines"
    except ValueError:  # a closed stream
        return "off"


def _plural(unit: str, count: float) -> str:
    return unit if count == 1 or unit.endswith("s") else unit + "s"


class Progress:
    """A counter of `total` units; shown as a bar on a TTY and as start/done lines otherwise."""

    def __init__(self, iterable=None, total: int | None = None, desc: str = "", unit: str = "it",
                 initial: int = 0, stream: IO[str] | None = None, disable: bool = False, leave: bool = False):
        if total is None and iterable is not None:
            try:
                total = len(iterable)
            except TypeError:
                total = None
        self.iterable, self.total, self.desc, self.unit = iterable, total, desc, unit
        self.n = initial
        self.initial = initial
        self.stream = sys.stderr if stream is None else stream
        self.mode = _mode(self.stream, disable)
        self.t0 = time.monotonic()
        self._bar = None
        self._closed = False
        if self.mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=desc, unit=unit, initial=initial, file=self.stream,
                             leave=leave, dynamic_ncols=True)
        elif self.mode == "lines":
            what = f"{total:,} {_plural(unit, total)}" if total is not None else unit + "s"
            resumed = f" (resuming at {initial:,})" if initial else ""
            self._line(f"start: {what}{resumed}")

    def _line(self, msg: str) -> None:
        prefix = f"[{self.desc}] " if self.desc else ""
        print(prefix + msg, file=self.stream, flush=True)

    def update(self, k: int = 1) -> None:
        self.n += k
        if self._bar is not None:
            self._bar.update(k)

    def set_postfix(self, text: str) -> None:
        """A short status shown beside the bar (and in the 'done' line)."""
        self.postfix = text
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=False)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        secs = time.monotonic() - self.t0
        if self._bar is not None:
            self._bar.close()
        elif self.mode == "lines":
            done = self.n - self.initial
            of = f"/{self.total:,}" if self.total is not None else ""
            rate = f" ({done / secs:,.0f} {_plural(self.unit, 2)}/s)" if secs > 0 and done else ""
            extra = f"; {self.postfix}" if getattr(self, "postfix", "") else ""
            self._line(f"done: {self.n:,}{of} {_plural(self.unit, self.n)} in {secs:.1f} s{rate}{extra}")

    def __iter__(self):
        try:
            for item in self.iterable:
                yield item
                self.update(1)
        finally:
            self.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress(iterable=None, total: int | None = None, desc: str = "", unit: str = "it", initial: int = 0,
             stream: IO[str] | None = None, disable: bool = False, leave: bool = False) -> Progress:
    return Progress(iterable, total, desc, unit, initial, stream, disable, leave)
