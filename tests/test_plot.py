"""hil_sim.plot (final formations) and trainer's training curves: pictures that explain themselves."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar  # noqa: E402

from swarmform.hil_sim.benchmark import ShapeResult  # noqa: E402
from swarmform.hil_sim.plot import finals_figure, plot_finals, radio_links  # noqa: E402
from swarmform.hil_sim.scoring import score_episode  # noqa: E402
from swarmform.hil_sim.templates import builtin  # noqa: E402


def _results(episodes=2):
    out = []
    rng = np.random.default_rng(0)
    for name in ("circular", "rectangular"):
        tpl = builtin(name, 10)
        noise = [rng.normal(0, 0.002 + 0.02 * e, tpl.points.shape) for e in range(episodes)]
        finals = np.stack([tpl.points + z for z in noise])
        scores = [score_episode(f, tpl.points) for f in finals]
        out.append(ShapeResult(tpl, {}, finals, scores))
    return out


def test_finals_figure_has_legend_columns_threshold_and_scale():
    fig = finals_figure(_results(2), per_shape=4, title="native boards over Zenoh, N = 10")
    try:
        labels = [t.get_text() for lg in fig.legends for t in lg.get_texts()]
        assert any(s.startswith("robot") for s in labels)
        assert any(s.startswith("target point") for s in labels)
        assert any(s.startswith("radio link") for s in labels)
        axes = fig.axes
        assert len(axes) == 4  # 2 shapes x 2 episodes: no empty columns for episodes not run
        heads = [t.get_text() for ax in axes for t in ax.texts]
        assert "episode 0" in heads and "episode 1" in heads
        assert axes[0].get_ylabel() == "circular" and axes[2].get_ylabel() == "rectangular"
        assert all("match_d" in ax.get_title() for ax in axes)
        assert all(any(isinstance(a, AnchoredSizeBar) for a in ax.artists) for ax in axes)
        notes = " ".join(t.get_text() for t in fig.texts)
        assert "d = 45 mm" in notes and "match_d < 0.25 d" in notes
        # one scale for every panel
        widths = {round(np.diff(ax.get_xlim())[0], 9) for ax in axes}
        assert len(widths) == 1
        # the title fits inside the figure
        fig.canvas.draw()
        box = fig._suptitle.get_window_extent()
        assert box.y1 <= fig.bbox.y1 and box.x0 >= 0 and box.x1 <= fig.bbox.x1
    finally:
        plt.close(fig)


def test_plot_finals_writes_png(tmp_path):
    out = tmp_path / "f.png"
    plot_finals(out, _results(1), per_shape=4)
    assert out.stat().st_size > 10_000


def test_radio_links_are_pairs_inside_r_comm():
    p = np.array([[0.0, 0.0], [0.1, 0.0], [0.25, 0.0]])
    segs = radio_links(p)
    assert segs.shape == (2, 2, 2)  # 0-1 (0.10 m) and 1-2 (0.15 m); 0-2 (0.25 m) is beyond r_comm 0.18 m


def test_training_curves_show_every_stage_with_a_legend():
    from swarmform.trainer.commands import curves_figure

    recs = []
    for k in range(4):
        ev = {"succ@0.25d": 0.2 * k, "succ@0.4d": 0.25 * k, "match_d": 1 - 0.2 * k} if k % 2 else {}
        recs.append({"stage": "bc", "iteration": k, "loss": 1 - 0.1 * k, "time": 60.0 * k, **ev})
    for k in range(4):
        recs.append({"stage": "ppo", "iteration": k, "return": -80 + k, "time": 300.0 + 60 * k,
                     **({"succ@0.25d": 0.9, "succ@0.4d": 1.0, "match_d": 0.1} if k % 2 else {})})
    fig = curves_figure(recs)
    try:
        first = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
        assert any("BC" in s for s in first) and any("PPO" in s for s in first)
        for ax in fig.axes[1:3]:
            names = [t.get_text() for t in ax.get_legend().get_texts()]
            assert any(s.startswith("bc") for s in names) and any(s.startswith("ppo") for s in names)
    finally:
        plt.close(fig)
