"""Final configurations, like the thesis' Figure 4.1: robots as discs, aligned template as grey crosses."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from .config import DEFAULT  # noqa: E402


def plot_finals(path: str | Path, results, per_shape: int = 4, title: str = "") -> None:
    rows = len(results)
    fig, axes = plt.subplots(rows, per_shape, figsize=(2.6 * per_shape, 2.6 * rows), squeeze=False)
    for r, res in enumerate(results):
        for c in range(per_shape):
            ax = axes[r][c]
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(res.finals):
                ax.axis("off")
                continue
            p, s = res.finals[c], res.scores[c]
            for x, y in p:
                ax.add_patch(Circle((x, y), DEFAULT.robot_radius, color="tab:blue", alpha=0.8))
            ax.plot(s.aligned[:, 0], s.aligned[:, 1], "x", color="0.5", ms=5)
            lo, hi = p.min(0) - 0.03, p.max(0) + 0.03
            half = max(hi - lo) / 2
            mid = (lo + hi) / 2
            ax.set_xlim(mid[0] - half, mid[0] + half)
            ax.set_ylim(mid[1] - half, mid[1] + half)
            ok = "ok" if s.match_d < 0.25 else ""
            ax.set_title(f"match {s.match_d:.3f}d {ok}", fontsize=8)
            if c == 0:
                ax.set_ylabel(res.template.label)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
