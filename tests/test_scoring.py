"""The scorer: best of 360 one-degree rotations, Hungarian matching, no scaling, no reflection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmform.hil_sim.scoring import METRICS, EpisodeScore, mean_row, score_episode, summarize
from swarmform.hil_sim.templates import BUILTIN, builtin
from swarmform.spec.world import DEFAULT

D = DEFAULT.d

# a hand-made chiral point set (an "F" in units of d): no rotation maps it onto its mirror image
F_SHAPE = np.array([[0, 0], [0, 1], [0, 2], [0, 3], [1, 3], [2, 3], [1, 1.5]], dtype=float) * D


def _rot(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _placed(q: np.ndarray, deg: float, shift, perm: np.ndarray) -> np.ndarray:
    """Robots on the template rotated by deg and shifted; robot i sits on point perm[i]."""
    return (q @ _rot(deg).T + np.asarray(shift))[perm]


@pytest.mark.parametrize("n", [10, 28])
@pytest.mark.parametrize("name", BUILTIN)
def test_exact_template_moved_rotated_permuted_scores_zero(name, n):
    rng = np.random.default_rng(n)
    q = builtin(name, n).points
    perm = rng.permutation(n)
    deg = 137
    s = score_episode(_placed(q, deg, (1.3, -0.7), perm), q)
    assert s.match_d < 1e-9
    assert s.agent_match == 1.0
    # the aligned template lies on the robots (as a set)
    final = _placed(q, deg, (1.3, -0.7), perm)
    np.testing.assert_allclose(s.aligned[s.assignment], final, atol=1e-9)


def test_exact_chiral_set_recovers_rotation_and_assignment():
    rng = np.random.default_rng(3)
    perm = rng.permutation(len(F_SHAPE))
    for deg in (0, 1, 59, 181, 359):
        s = score_episode(_placed(F_SHAPE, deg, (-2.0, 5.0), perm), F_SHAPE)
        assert s.match_d < 1e-9
        assert s.rotation_deg == deg
        np.testing.assert_array_equal(s.assignment, perm)


@pytest.mark.parametrize("name", BUILTIN)
def test_non_integer_rotation_costs_at_most_the_grid(name):
    q = builtin(name, 28).points
    s = score_episode(q @ _rot(42.5).T, q)
    assert s.match_d < 0.04
    # a half-degree offset is not free for shapes without a fine rotational symmetry
    if name != "circular":
        assert s.match_d > 1e-3


@pytest.mark.parametrize("name", ["triangular", "hexagonal", "rectangular"])
def test_gaussian_noise_scores_about_the_noise_level(name):
    rng = np.random.default_rng(7)
    q = builtin(name, 28).points
    sigma = 0.05 * D
    expected = sigma * math.sqrt(math.pi / 2) / D  # mean of a 2-D Gaussian's radius, in d
    got = np.mean([score_episode(q + rng.normal(0, sigma, q.shape), q).match_d for _ in range(3)])
    assert 0.5 * expected < got < 1.5 * expected


@pytest.mark.parametrize("n", [10, 28])
def test_random_points_fail(n):
    rng = np.random.default_rng(11)
    q = builtin("triangular", n).points
    side = DEFAULT.start_side(n)
    for _ in range(3):
        s = score_episode(rng.uniform(-side / 2, side / 2, (n, 2)), q)
        assert s.match_d > 0.4
        assert s.agent_match < 0.5


def test_no_reflection():
    mirror = F_SHAPE * np.array([-1.0, 1.0])
    assert score_episode(F_SHAPE, F_SHAPE).match_d < 1e-12
    s = score_episode(mirror, F_SHAPE)
    assert s.match_d > 0.2
    assert s.agent_match < 1.0


def test_no_scaling():
    q = builtin("hexagonal", 10).points
    s = score_episode(1.5 * q, q)
    # every point of q sits 0.5 |q_k| away from its scaled copy; rotation cannot help
    assert s.match_d == pytest.approx(0.5 * np.hypot(q[:, 0], q[:, 1]).mean() / D, rel=1e-9)


def test_agent_match_counts_robots_within_a_quarter_d():
    q = builtin("rectangular", 10).points
    p = q.copy()
    # move 3 robots by 0.4 d straight away from their neighbours' line: far enough to miss
    p[[0, 4, 9], 1] += np.array([1.0, 1.0, -1.0]) * 0.4 * D
    s = score_episode(p, q)
    assert s.agent_match == pytest.approx(0.7)
    # rotation 0 with the identity assignment is one candidate, so the best is no worse
    pc, qc = p - p.mean(0), q - q.mean(0)
    identity = np.hypot(*(pc - qc).T).mean() / D
    assert 0.05 < s.match_d <= identity + 1e-12


def test_mismatched_sizes_raise():
    with pytest.raises(ValueError, match="10 robots against a template of 9 points"):
        score_episode(np.zeros((10, 2)), np.zeros((9, 2)))


def _score(md: float, am: float, worst: float) -> EpisodeScore:
    return EpisodeScore(md, am, worst, 0, np.arange(3), np.zeros((3, 2)))


def test_summarize_hand_made():
    scores = [_score(0.1, 1.0, 0.2), _score(0.25, 0.5, 0.5), _score(0.4, 0.0, 0.9), _score(0.7, 0.75, 1.5)]
    m = summarize(scores, np.array([2, 4, 6, 0]), n=4)
    assert set(m) == set(METRICS)
    assert m["succ@0.4d"] == pytest.approx(0.5)  # 0.1 and 0.25; 0.4 is not < 0.4
    assert m["succ@0.25d"] == pytest.approx(0.25)  # only 0.1
    assert m["worst_robot"] == pytest.approx(0.25)  # only the first has every robot within 0.25 d
    assert m["agent_match"] == pytest.approx(0.5625)
    assert m["match_d"] == pytest.approx(0.3625)
    assert m["coll_per_n"] == pytest.approx(3.0 / 4)


def test_mean_row():
    rows = [dict.fromkeys(METRICS, 1.0), dict.fromkeys(METRICS, 0.0), dict.fromkeys(METRICS, 0.5)]
    rows[2]["match_d"] = 2.0
    out = mean_row(rows)
    assert out["succ@0.4d"] == pytest.approx(0.5)
    assert out["match_d"] == pytest.approx(1.0)


def test_worst_robot_sees_the_one_robot_the_mean_hides():
    """Nine robots in place and one 1 d off: the mean passes (under 0.25 d), the worst robot fails."""
    from swarmform.hil_sim.templates import builtin

    q = builtin("circular", 10).points
    p = q.copy()
    p[0] += (q[0] - q.mean(0)) / np.linalg.norm(q[0] - q.mean(0)) * D  # straight out, 1 d
    s = score_episode(p, q)
    assert s.match_d < 0.25 and s.worst_d > 0.5
    m = summarize([s], np.zeros(1), 10)
    assert m["succ@0.25d"] == 1.0 and m["worst_robot"] == 0.0
    exact = score_episode(q, q)
    assert exact.worst_d < 1e-9 and summarize([exact], np.zeros(1), 10)["worst_robot"] == 1.0
