"""`swarmform replay LOG --out FILE.gif`: an animation of one episode from a runtime log.

The log is what `swarmform run --record LOG.jsonl` (and the demo) writes: one JSON line per tick,
{"shape", "episode", "tick", "pos": [[x, y], ...] (before that tick's step), "alive", "misses",
"onsets", "stale", "delivered"} and optionally "heading": [theta, ...], then one
{"episode_summary": {...}} line per episode.

Each frame shows the robots (body, and a stick along the heading), the radio links of that tick
(pairs closer than r_comm), the target points where the scorer matches them at the end of the
episode (each drawn in the colour of the robot it is matched to), the tick counter and a scale bar.
Long episodes are subsampled to at most `max_frames` frames (the first and last tick always shown).

When the log has no "heading", it is taken from the start sampler for tick 0 (if --seed gives the
logged start positions) and from the direction of travel afterwards, which the unicycle moves along
(forwards or backwards: the sign closer to the previous heading is kept); the legend says so.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from swarmform.spec.errors import InputError
from swarmform.spec.world import DEFAULT

# numpy, matplotlib and the scorer load inside the functions: `swarmform` builds its parser from
# add_replay_arguments below on every call, and `swarmform --help` must stay instant.
if TYPE_CHECKING:
    import numpy as np


class ReplayError(InputError):
    """A log that cannot be replayed; the message names the file and the problem."""


@dataclass
class Episode:
    shape: str
    episode: int
    ticks: np.ndarray  # (T,)
    pos: np.ndarray  # (T, N, 2) before each tick's step
    heading: np.ndarray | None  # (T, N) when the log has it
    summary: dict | None
    targets: list[str] | None = None  # (T,) the shape scored at each tick (a run with --switch)


def read_log(path: str | Path) -> list[Episode]:
    """Every episode of a --record log, in file order."""
    import numpy as np
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read the log ({exc.strerror})") from None
    rows: dict[tuple[str, int], list[dict]] = {}
    summaries: dict[tuple[str, int], dict] = {}
    for k, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            doc = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ReplayError(f"{path}:{k}: not a JSON line ({exc})") from None
        if "episode_summary" in doc:
            s = doc["episode_summary"]
            summaries[(s.get("shape"), int(s.get("episode", -1)))] = s
            continue
        if not {"shape", "episode", "tick", "pos"} <= set(doc):
            raise ReplayError(f"{path}:{k}: a tick line needs shape, episode, tick and pos")
        rows.setdefault((doc["shape"], int(doc["episode"])), []).append(doc)
    if not rows:
        raise ReplayError(f"{path}: no tick lines (write one with `swarmform run --record LOG.jsonl`)")
    out = []
    for (shape, ep), rs in rows.items():
        rs.sort(key=lambda r: r["tick"])
        pos = np.asarray([r["pos"] for r in rs], dtype=float)
        heading = (np.asarray([r["heading"] for r in rs], dtype=float)
                   if all("heading" in r for r in rs) else None)
        targets = [r["target"] for r in rs] if all("target" in r for r in rs) else None
        out.append(Episode(shape, ep, np.asarray([r["tick"] for r in rs]), pos, heading,
                           summaries.get((shape, ep)), targets))
    return out


def estimate_heading(pos: np.ndarray, start: np.ndarray | None = None,
                     min_step: float = 0.2 * DEFAULT.step_len) -> np.ndarray:
    """(T, N) headings from (T, N, 2) positions: the unicycle moves along its new heading, so the
    heading after step t-1 is the direction of pos[t] - pos[t-1], up to the sign of the speed; the
    sign nearer the previous heading wins (a turn is at most pi/6 per step).  Robots that barely moved
    keep their heading."""
    import numpy as np
    disp = np.diff(pos, axis=0)
    ang = np.arctan2(disp[..., 1], disp[..., 0])
    moved = np.hypot(disp[..., 0], disp[..., 1]) > min_step
    h = np.empty(pos.shape[:2])
    if start is not None:
        h[0] = start
    else:  # first clear motion of each robot, else 0
        first = np.argmax(moved, axis=0)
        h[0] = np.where(moved.any(0), ang[first, np.arange(pos.shape[1])], 0.0)
    for t in range(1, len(pos)):
        a, prev = ang[t - 1], h[t - 1]
        back = a + math.pi
        fwd_err = np.abs(np.angle(np.exp(1j * (a - prev))))
        back_err = np.abs(np.angle(np.exp(1j * (back - prev))))
        est = np.angle(np.exp(1j * np.where(fwd_err <= back_err, a, back)))
        h[t] = np.where(moved[t - 1], est, prev)
    return h


def _template(ep: Episode, n: int, shape_file: str | None, name: str | None = None):
    from .templates import BUILTIN, builtin, resolve

    name = ep.shape if name is None else name
    if shape_file and (name == ep.shape or Path(shape_file).stem == name):
        return resolve(shape_file, n)[0]
    if name in BUILTIN:
        return builtin(name, n)
    raise ReplayError(f"episode {ep.episode} is of user shape {name!r}: pass its file with --shape-file")


def _segments(ep: Episode) -> list[tuple[int, int, str]]:
    """(first, last) frame index and shape of each stretch of ticks scored on one shape (one stretch
    without --switch)."""
    if not ep.targets:
        return [(0, len(ep.ticks) - 1, ep.shape)]
    out, start = [], 0
    for k in range(1, len(ep.targets) + 1):
        if k == len(ep.targets) or ep.targets[k] != ep.targets[start]:
            out.append((start, k - 1, ep.targets[start]))
            start = k
    return out


def _start_heading(ep: Episode, n: int, seed: int | None) -> np.ndarray | None:
    if seed is None:
        return None
    import numpy as np

    from .start import sample_episode

    st = sample_episode(n, seed, ep.episode)
    return st.heading if np.allclose(st.pos, ep.pos[0], atol=1e-9) else None


def frame_ticks(count: int, max_frames: int) -> np.ndarray:
    """Indices of the frames kept: evenly spaced, the first and the last always."""
    import numpy as np
    if count <= max_frames:
        return np.arange(count)
    return np.unique(np.round(np.linspace(0, count - 1, max(2, max_frames))).astype(int))


def write_replay(log_path: str | Path, out_path: str | Path, shape: str | None = None,
                 episode: int | None = None, max_frames: int = 100, fps: int = 10, seed: int | None = 0,
                 shape_file: str | None = None, size_in: float = 5.0, dpi: int = 80) -> dict:
    """Animate one episode of `log_path` into `out_path` (.gif; .png writes the last frame only).

    shape/episode pick the episode (default: the first in the log).  Returns a small description:
    {"shape", "episode", "frames", "ticks", "size": (w, h), "heading": "logged"|"estimated"}.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.animation import PillowWriter
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    from .plot import LINK, radio_links, scale_bar
    from .scoring import score_episode

    eps = read_log(log_path)
    pick = [e for e in eps
            if (shape is None or e.shape == shape) and (episode is None or e.episode == episode)]
    if not pick:
        have = ", ".join(f"{e.shape}/{e.episode}" for e in eps)
        raise ReplayError(f"{log_path}: no episode shape={shape} episode={episode} (the log has {have})")
    ep = pick[0]
    n = ep.pos.shape[1]
    cfg = DEFAULT
    # each shape of the episode (several after formation switches), scored where its stretch ends
    segs = [(a, b, _template(ep, n, shape_file, name)) for a, b, name in _segments(ep)]
    seg_scores = [score_episode(ep.pos[b], t.points, cfg.d) for a, b, t in segs]
    score = seg_scores[-1]
    if ep.heading is not None:
        heading, how = ep.heading, "logged"
    else:
        heading, how = estimate_heading(ep.pos, _start_heading(ep, n, seed)), "estimated"
    idx = frame_ticks(len(ep.ticks), max_frames)

    colours = plt.get_cmap("tab10" if n <= 10 else "turbo")(np.linspace(0, 1, n) if n > 10 else np.arange(n))
    pts = np.concatenate([ep.pos.reshape(-1, 2), *[s.aligned for s in seg_scores]])
    lo, hi = pts.min(0) - 0.03, pts.max(0) + 0.03
    half, mid = float((hi - lo).max()) / 2, (lo + hi) / 2

    foot, head = 0.95, 0.35  # inches below (legend, result) and above (title) the square arena
    side = 0.94 * size_in
    fig_h = foot + side + head
    fig = plt.figure(figsize=(size_in, fig_h), dpi=dpi)
    ax = fig.add_axes([0.03, foot / fig_h, side / size_in, side / fig_h])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    scale_bar(ax)
    # targets: where the scorer matches them at the end, in the colour of the robot matched to each
    def owners(sc):
        owner = np.empty(n, dtype=int)
        owner[sc.assignment] = np.arange(n)
        return colours[owner]

    marks = ax.scatter(score.aligned[:, 0], score.aligned[:, 1], marker="+", s=60, c=owners(score), lw=1.6,
                       zorder=4)
    links = LineCollection([], **LINK, zorder=1)
    ax.add_collection(links)
    bodies = [ax.add_patch(Circle((0, 0), cfg.robot_radius, facecolor=colours[i], edgecolor="black",
                                  alpha=0.6, lw=0.6, zorder=2)) for i in range(n)]
    sticks = LineCollection([], colors="black", lw=1.2, zorder=3)
    ax.add_collection(sticks)
    title = ax.set_title("", fontsize=9)
    summ = ep.summary or {}
    end = (f"end: match_d {score.match_d:.3f} d ({'success' if score.match_d < 0.25 else 'miss'}), "
           f"agent match {score.agent_match:.2f}")
    if "collisions" in summ:
        end += f", contacts {summ['collisions']}"
    handles = [Line2D([], [], marker="o", ls="none", ms=9, markerfacecolor="tab:blue", alpha=0.6,
                      markeredgecolor="black", label=f"robot (radius {cfg.robot_radius * 1000:.0f} mm)"),
               Line2D([], [], color="black", lw=1.2,
                      label="heading" + (" (from travel)" if how == "estimated" else "")),
               Line2D([], [], marker="+", ls="none", ms=8, mew=1.6, color="tab:blue",
                      label="target (same colour: robot matched at end)"),
               Line2D([], [], **LINK, label=f"radio link (< {cfg.r_comm * 1000:.0f} mm)")]
    fig.legend(handles=handles, loc="lower center", ncol=2, fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, 0.3 / fig_h))
    fig.text(0.5, 0.08 / fig_h, end, ha="center", va="bottom", fontsize=7.5)
    stick = cfg.robot_radius * 1.6
    last = int(ep.ticks[-1])

    def draw(k: int) -> None:
        p, h = ep.pos[k], heading[k]
        for i, b in enumerate(bodies):
            b.center = (p[i, 0], p[i, 1])
        tip = p + stick * np.stack([np.cos(h), np.sin(h)], 1)
        sticks.set_segments(np.stack([p, tip], 1))
        links.set_segments(radio_links(p, cfg.r_comm))
        seg = next(j for j, (a, b, _) in enumerate(segs) if a <= k <= b)
        if len(segs) > 1:  # the targets of the shape the swarm is on at this frame
            marks.set_offsets(seg_scores[seg].aligned)
            marks.set_color(owners(seg_scores[seg]))
        title.set_text(f"{segs[seg][2].label}, N = {n}, episode {ep.episode}: "
                       f"tick {int(ep.ticks[k])} / {last} "
                       f"({int(ep.ticks[k]) * cfg.dt:.1f} s)")

    out_path = Path(out_path)
    width, height = fig.canvas.get_width_height()
    try:
        if out_path.suffix.lower() == ".png":
            draw(idx[-1])
            fig.savefig(out_path, dpi=dpi)
        else:
            writer = PillowWriter(fps=fps)
            with writer.saving(fig, str(out_path), dpi):
                for k in idx:
                    draw(k)
                    writer.grab_frame()
    finally:
        plt.close(fig)
    frames = 1 if out_path.suffix.lower() == ".png" else len(idx)
    return {"shape": ep.shape, "episode": ep.episode, "frames": frames, "ticks": len(ep.ticks),
            "size": (width, height), "heading": how}


def add_replay_arguments(p) -> None:
    p.add_argument("log", help="a log written by `swarmform run --record LOG.jsonl` (or the demo's)")
    p.add_argument("--out", required=True, help="FILE.gif (or FILE.png: the last frame only)")
    p.add_argument("--shape", default=None, help="which shape's episode (default: the first in the log)")
    p.add_argument("--episode", type=int, default=None, help="which episode (default: the first)")
    p.add_argument("--shape-file", default=None, help="the JSON file of a user shape")
    p.add_argument("--seed", type=int, default=0, help="the run's --seed (start headings; default 0)")
    p.add_argument("--max-frames", type=int, default=100, help="subsample longer episodes (default 100)")
    p.add_argument("--fps", type=int, default=10, help="frames per second (default 10: real time at "
                   "dt = 0.1 s when no frame is dropped)")


def cmd_replay(args) -> int:
    if args.max_frames < 2:
        raise ReplayError(f"--max-frames {args.max_frames}: need at least 2")
    info = write_replay(args.log, args.out, shape=args.shape, episode=args.episode,
                        max_frames=args.max_frames, fps=args.fps, seed=args.seed, shape_file=args.shape_file)
    w, h = info["size"]
    print(f"{args.out}: {info['shape']} episode {info['episode']}, {info['frames']} frames of "
          f"{info['ticks']} ticks, {w}x{h} px, heading {info['heading']}")
    return 0
