"""Final configurations, like the thesis' Figure 4.1, drawn so that the picture explains itself.

One row per shape, one column per episode.  Each panel shows the robots' bodies at the end, the
template points where the scorer placed them (best rotation, Hungarian matching), a dotted ring of
radius 0.25 d around each point (a robot inside it is "matched"), the radio links of the last tick
(pairs closer than r_comm) and a scale bar.  All panels share one scale.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from swarmform.spec.world import DEFAULT  # noqa: E402

from .scoring import SUCCESS_D  # noqa: E402

ROBOT = dict(facecolor="tab:blue", edgecolor="navy", alpha=0.55, lw=0.8)
TARGET = dict(marker="+", color="black", ms=7, mew=1.3, ls="none")
RING = dict(fill=False, ls="-", lw=0.7, color="tab:green")
CENTRE = dict(marker=".", color="navy", ms=3, ls="none")
LINK = dict(color="0.6", lw=0.5, alpha=0.6)


def radio_links(pos: np.ndarray, r_comm: float = DEFAULT.r_comm) -> np.ndarray:
    """(L, 2, 2) segments between every pair closer than r_comm (the neighbour relation)."""
    pos = np.asarray(pos, dtype=float)
    diff = pos[:, None] - pos[None]
    i, j = np.nonzero(np.triu((diff**2).sum(-1) < r_comm**2, 1))
    return np.stack([pos[i], pos[j]], 1) if len(i) else np.zeros((0, 2, 2))


def scale_bar(ax, length: float = DEFAULT.d, label: str | None = None, loc: str = "lower left") -> None:
    from matplotlib.font_manager import FontProperties
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    label = label or f"d = {length * 1000:.0f} mm"
    ax.add_artist(AnchoredSizeBar(ax.transData, length, label, loc, pad=0.3, sep=2, frameon=False,
                                  size_vertical=length / 12, fontproperties=FontProperties(size=6),
                                  label_top=False))


def legend_handles(ring: bool = True, links: bool = True, heading: bool = False) -> list:
    cfg = DEFAULT
    h = [Line2D([], [], marker="o", ls="none", ms=9, markerfacecolor=ROBOT["facecolor"],
                markeredgecolor=ROBOT["edgecolor"], alpha=ROBOT["alpha"],
                label=f"robot: body (radius {cfg.robot_radius * 1000:.0f} mm) and centre"),
         Line2D([], [], **TARGET, label="target point (template at its best rotation)")]
    if ring:
        h.append(Line2D([], [], marker="o", ls="none", ms=9, markerfacecolor="none",
                        markeredgecolor=RING["color"],
                        label="0.25 d ring around a target (centre inside: matched)"))
    if links:
        h.append(Line2D([], [], **LINK, label=f"radio link (< {cfg.r_comm * 1000:.0f} mm) at the last tick"))
    if heading:
        h.append(Line2D([], [], color="black", lw=1.2, label="heading"))
    return h


def _limits(results) -> float:
    """Half the side of a square window that holds every panel's robots and targets."""
    half = 0.0
    for res in results:
        for p, s in zip(res.finals, res.scores, strict=False):
            pts = np.concatenate([p, s.aligned])
            half = max(half, float((pts.max(0) - pts.min(0)).max()) / 2)
    return half + DEFAULT.robot_radius + 0.25 * DEFAULT.d


def finals_figure(results, per_shape: int = 4, title: str = "", episode_labels=None):
    """The figure of `plot_finals` (returned, not saved, so tests can look at its artists).

    episode_labels: one caption per column (default "episode 0", "episode 1", ...: for the runtime
    those are episodes 0..K-1 of its --seed; for eval, the first episodes of seed 0).
    """
    cfg = DEFAULT
    rows = len(results)
    per_shape = max(1, min(per_shape, max((len(r.finals) for r in results), default=1)))
    labels = [f"episode {c}" for c in range(per_shape)] if episode_labels is None else list(episode_labels)
    ncol = 1 if per_shape <= 2 else 2
    foot = 0.55 + 0.17 * (4 if ncol == 1 else 2) + 0.2  # legend and note below the panels, inches
    height = 2.5 * rows + 0.85 + foot
    fig, axes = plt.subplots(rows, per_shape, figsize=(2.5 * per_shape + 0.6, height),
                             squeeze=False)
    half = _limits(results) if rows else 0.1
    ring_r = 0.25 * cfg.d
    for r, res in enumerate(results):
        for c in range(per_shape):
            ax = axes[r][c]
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.annotate(labels[c], (0.5, 1.0), xytext=(0, 24), xycoords="axes fraction",
                            textcoords="offset points", ha="center", va="bottom", fontsize=9,
                            fontweight="bold")
            if c == 0:
                ax.set_ylabel(res.template.label, fontsize=10, fontweight="bold")
            if c >= len(res.finals):
                ax.set_frame_on(False)
                ax.text(0.5, 0.5, "(not run)", ha="center", va="center", transform=ax.transAxes,
                        fontsize=7, color="0.5")
                continue
            p, s = res.finals[c], res.scores[c]
            ax.add_collection(LineCollection(radio_links(p, cfg.r_comm), **LINK, zorder=1))
            for x, y in p:
                ax.add_patch(Circle((x, y), cfg.robot_radius, **ROBOT, zorder=2))
            ax.plot(p[:, 0], p[:, 1], **CENTRE, zorder=2.5)
            for x, y in s.aligned:
                ax.add_patch(Circle((x, y), ring_r, **RING, zorder=3))
            ax.plot(s.aligned[:, 0], s.aligned[:, 1], **TARGET, zorder=4)
            mid = (np.concatenate([p, s.aligned]).max(0) + np.concatenate([p, s.aligned]).min(0)) / 2
            ax.set_xlim(mid[0] - half, mid[0] + half)
            ax.set_ylim(mid[1] - half, mid[1] + half)
            ok = s.match_d < SUCCESS_D
            ax.set_title(f"match_d {s.match_d:.3f} d: {'success' if ok else 'miss'}\n"
                         f"agent match {s.agent_match:.2f}", fontsize=7.5,
                         color="black" if ok else "tab:red")
            scale_bar(ax)
    head = title or "final formations"
    fig.suptitle(head, fontsize=11, y=1 - 0.08 / height)
    fig.legend(handles=legend_handles(), loc="lower center", ncol=ncol, fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, 0.4 / height))
    fig.text(0.5, 0.005,
             f"d = {cfg.d * 1000:.0f} mm, the template spacing.  match_d: mean robot-to-target distance / d "
             f"after the best rotation;\nsuccess (succ@0.25d) when match_d < {SUCCESS_D} d.  "
             "All panels share one scale.",
             ha="center", va="bottom", fontsize=6.5, color="0.25")
    bottom = foot / height
    top = 1 - 0.85 / height
    fig.subplots_adjust(left=0.06, right=0.99, bottom=bottom, top=top, wspace=0.06, hspace=0.32)
    return fig


def plot_finals(path: str | Path, results, per_shape: int = 4, title: str = "", episode_labels=None) -> None:
    fig = finals_figure(results, per_shape, title, episode_labels)
    fig.savefig(path, dpi=110)
    plt.close(fig)
