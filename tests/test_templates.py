"""Target shapes of BENCHMARK.md: the four builtins for many N, and user JSON shape files."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from swarmform.hil_sim.scoring import score_episode
from swarmform.hil_sim.templates import (
    BUILTIN,
    ShapeError,
    builtin,
    circular,
    grid_shape,
    hexagonal,
    load_shape_file,
    rectangular,
    resolve,
    triangular,
)
from swarmform.spec.world import DEFAULT

D = DEFAULT.d
SIZES = [*range(3, 13), 21, 28, 37, 50]
HEX_FIXED = (10, 21, 28)


def _dist(points: np.ndarray) -> np.ndarray:
    diff = points[:, None, :] - points[None, :, :]
    return np.sqrt((diff**2).sum(-1))


def _tolerance(name: str, n: int) -> float:
    # the hexagonal reference templates are given to 4 decimals of d; everything else is computed
    return 1e-3 if (name == "hexagonal" and n in HEX_FIXED) else 1e-8


# ---- the four builtins --------------------------------------------------------------------------
@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_count_spacing_and_centre(name, n):
    t = builtin(name, n)
    assert t.name == name
    assert t.points.shape == (n, 2)
    assert t.n == n
    assert np.all(np.isfinite(t.points))
    assert np.abs(t.points.mean(0)).max() < 1e-12, "templates are centred on their centroid"
    dist = _dist(t.points) + np.eye(n) * 1e9
    nearest = dist.min(1)
    tol = _tolerance(name, n)
    # every point has a nearest neighbour at exactly the spacing d ...
    np.testing.assert_allclose(nearest, D, rtol=tol, atol=0)
    # ... and no two points are closer than d
    assert dist.min() >= D * (1 - tol)
    # the distance matrix the robots use is the one of the points
    np.testing.assert_allclose(t.distances, _dist(t.points), atol=1e-15)
    assert np.allclose(t.distances, t.distances.T)


@pytest.mark.parametrize("n", SIZES)
def test_circle_adjacent_chord_is_d(n):
    p = circular(n)
    radius = D / (2 * math.sin(math.pi / n))
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]), radius, rtol=1e-12)
    order = np.argsort(np.arctan2(p[:, 1], p[:, 0]))
    q = p[order]
    chords = np.hypot(*(np.roll(q, -1, axis=0) - q).T)
    np.testing.assert_allclose(chords, D, rtol=1e-12)


# Three coincidences of plane geometry, not of the code: at N = 3 the first row-by-row triangle
# and the 3-circle are both the equilateral triangle of side d; at N = 4 the 4-circle and the 2x2
# grid are both the square of side d; at N = 6 the central honeycomb cell and the 6-circle are both
# the regular hexagon of side d.
COINCIDENT = {3: {("circular", "triangular")}, 4: {("circular", "rectangular")},
              6: {("circular", "hexagonal")}}


def _signature(name: str, n: int) -> np.ndarray:
    return np.sort(builtin(name, n).distances.ravel())


@pytest.mark.parametrize("n", SIZES)
def test_four_shapes_are_distinct(n):
    sig = {name: _signature(name, n) for name in BUILTIN}
    same = {tuple(sorted(pair)) for pair in itertools.combinations(BUILTIN, 2)
            if np.allclose(sig[pair[0]], sig[pair[1]], atol=1e-6 * D)}
    assert same == COINCIDENT.get(n, set())


def test_triangular_rows():
    # N = k(k+1)/2: row r holds r + 1 points at x = (j - r/2) d, y = -r (sqrt(3)/2) d
    for k in (3, 4, 6, 7):
        n = k * (k + 1) // 2
        expected = np.array([((j - r / 2) * D, -r * math.sqrt(3) / 2 * D)
                             for r in range(k) for j in range(r + 1)])
        expected -= expected.mean(0)
        np.testing.assert_allclose(triangular(n), expected, atol=1e-15)
    # other N: the first N points row by row (N = 8: rows of 1, 2, 3 and the first 2 of row 3)
    p8 = triangular(8)
    rows_pts = [((j - r / 2) * D, -r * math.sqrt(3) / 2 * D) for r in range(4) for j in range(r + 1)]
    first8 = np.array(rows_pts[:8])
    np.testing.assert_allclose(p8, first8 - first8.mean(0), atol=1e-15)
    rows = np.unique(np.round(p8[:, 1] / D, 9))
    assert len(rows) == 4


@pytest.mark.parametrize(("n", "dims"), [(10, (2, 5)), (21, (3, 7)), (28, (4, 7)), (12, (3, 4)),
                                         (9, (3, 3)), (6, (2, 3)), (50, (5, 10))])
def test_grid_dimensions(n, dims):
    assert grid_shape(n) == dims
    p = rectangular(n)
    assert len(np.unique(np.round(p[:, 0] / D, 9))) == dims[1]  # columns
    assert len(np.unique(np.round(p[:, 1] / D, 9))) == dims[0]  # rows


@pytest.mark.parametrize("n", [3, 5, 7, 11, 37])
def test_prime_grid_is_a_line(n):
    assert grid_shape(n) == (1, n)
    p = rectangular(n)
    np.testing.assert_allclose(p[:, 1], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.diff(np.sort(p[:, 0])), D, rtol=1e-12)


# BENCHMARK.md's hexagonal reference templates, in units of d
HEX_SPEC = {
    10: "(-0.5000, 1.7321), (0.5000, 1.7321), (-1.0000, 0.8660), (1.0000, 0.8660), (-0.5000, 0.0000), "
        "(0.5000, 0.0000), (-1.0000, -0.8660), (1.0000, -0.8660), (-0.5000, -1.7321), (0.5000, -1.7321)",
    21: "(-1.3571, 2.5981), (-0.3571, 2.5981), (-1.8571, 1.7321), (0.1429, 1.7321), (1.1429, 1.7321), "
        "(-1.3571, 0.8660), (-0.3571, 0.8660), (1.6429, 0.8660), (2.6429, 0.8660), (-1.8571, 0.0000), "
        "(0.1429, 0.0000), (1.1429, 0.0000), (-1.3571, -0.8660), (-0.3571, -0.8660), (1.6429, -0.8660), "
        "(2.6429, -0.8660), (-1.8571, -1.7321), (0.1429, -1.7321), (1.1429, -1.7321), "
        "(-1.3571, -2.5981), (-0.3571, -2.5981)",
    28: "(-1.2990, 2.5000), (0.4330, 2.5000), (2.1651, 2.5000), (-2.1651, 2.0000), (-0.4330, 2.0000), "
        "(1.2990, 2.0000), (-2.1651, 1.0000), (-0.4330, 1.0000), (1.2990, 1.0000), (3.0311, 1.0000), "
        "(-3.0311, 0.5000), (-1.2990, 0.5000), (0.4330, 0.5000), (2.1651, 0.5000), (-3.0311, -0.5000), "
        "(-1.2990, -0.5000), (0.4330, -0.5000), (2.1651, -0.5000), (-2.1651, -1.0000), "
        "(-0.4330, -1.0000), (1.2990, -1.0000), (3.0311, -1.0000), (-2.1651, -2.0000), "
        "(-0.4330, -2.0000), (1.2990, -2.0000), (-1.2990, -2.5000), (0.4330, -2.5000), (2.1651, -2.5000)",
}


def _parse(spec: str) -> np.ndarray:
    nums = [float(x) for x in spec.replace("(", "").replace(")", "").split(",")]
    return np.array(nums).reshape(-1, 2)


@pytest.mark.parametrize("n", HEX_FIXED)
def test_hexagonal_fixed_coordinates(n):
    want = _parse(HEX_SPEC[n]) * D
    assert len(want) == n
    np.testing.assert_allclose(hexagonal(n), want - want.mean(0), atol=1e-12)


@pytest.mark.parametrize("n", HEX_FIXED)
@pytest.mark.parametrize("mirror", [(1.0, -1.0), (-1.0, 1.0)])
def test_hexagonal_fixed_are_mirror_symmetric(n, mirror):
    q = builtin("hexagonal", n).points
    s = score_episode(q * np.array(mirror), q)
    assert s.match_d < 1e-3
    assert s.agent_match == 1.0


@pytest.mark.parametrize("n", [n for n in SIZES if n not in HEX_FIXED])
def test_hexagonal_other_n_are_mirror_symmetric_too(n):
    q = builtin("hexagonal", n).points
    best = min(score_episode(q * np.array(m), q).match_d for m in ((1.0, -1.0), (-1.0, 1.0)))
    assert best < 1e-3


def test_a_chiral_template_is_not_its_own_mirror_image():
    # the control of the tests above: 8 points row by row of the triangle are chiral
    q = builtin("triangular", 8).points
    for mirror in ((1.0, -1.0), (-1.0, 1.0)):
        assert score_episode(q * np.array(mirror), q).match_d > 0.15


def test_hexagonal_other_n_take_vertices_nearest_the_cell_centre_counter_clockwise():
    cell = np.array([(math.cos(k * math.pi / 3), math.sin(k * math.pi / 3)) for k in range(6)])
    for n, want in ((3, cell[:3]), (6, cell), (7, np.vstack([cell, [(2.0, 0.0)]])),
                    (8, np.vstack([cell, [(2.0, 0.0), (1.0, math.sqrt(3))]]))):
        want = want * D
        np.testing.assert_allclose(hexagonal(n), want - want.mean(0), atol=1e-9 * D)


def test_label_large_circular():
    assert builtin("circular", 10).label == "circular"
    assert builtin("circular", 21).label == "large circular"
    assert builtin("hexagonal", 28).label == "hexagonal"


def test_builtin_rejects_bad_name_and_small_n():
    with pytest.raises(ShapeError, match="unknown shape 'star'"):
        builtin("star", 10)
    with pytest.raises(ShapeError, match="N >= 3"):
        builtin("circular", 2)


# ---- user shape files ---------------------------------------------------------------------------
def _write(tmp_path, doc, name="shape.json") -> str:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return str(path)


def test_valid_shape_file_loads(tmp_path):
    pts = [[0.0, 0.0], [0.05, 0.0], [0.0, 0.06], [0.1, 0.1]]
    path = _write(tmp_path, {"name": "kite", "points": pts})
    t = load_shape_file(path, n=4)
    assert t.name == "kite"
    assert t.n == 4
    np.testing.assert_allclose(t.points, np.array(pts) - np.mean(pts, axis=0), atol=1e-15)
    np.testing.assert_allclose(t.distances[0, 1], 0.05, atol=1e-15)
    # name defaults to the file stem; resolve() routes a path to the loader
    path2 = _write(tmp_path, {"points": pts}, "arrow.json")
    (t2,) = resolve(path2, 4)
    assert t2.name == "arrow"
    assert [t.name for t in resolve("all", 7)] == list(BUILTIN)
    assert [t.name for t in resolve("circular", 7)] == ["circular"]


BAD_FILES = [
    ("too_few", {"points": [[0, 0], [0.1, 0]]}, None, ["at least 3 points", "got 2"]),
    ("too_close", {"points": [[0, 0], [0.1, 0], [0.1, 0.029]]}, None,
     ["points 1 and 2", "0.0290 m apart", "closer than the robot diameter"]),
    ("nan", '{"points": [[0, 0], [0.1, 0], [NaN, 0.1]]}', None, ["point 2", "not finite"]),
    ("inf", '{"points": [[0, 0], [0.1, 0], [0.2, Infinity]]}', None, ["point 2", "not finite"]),
    ("count", {"points": [[0, 0], [0.1, 0], [0.2, 0]]}, 5, ["3 points", "--n 5"]),
    ("bad_json", '{"points": [[0, 0], [0.1, 0]', None, ["not a readable JSON file"]),
    ("not_pairs", {"points": [[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]]}, None, ["[x, y] pairs"]),
    ("no_points", {"name": "x"}, None, ["expected an object"]),
    ("ragged", {"points": [[0, 0], [0.1], [0.2, 0]]}, None, ["list of [x, y]"]),
]


@pytest.mark.parametrize(("stem", "doc", "n", "words"), BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_shape_file_raises_shape_error(tmp_path, stem, doc, n, words):
    path = _write(tmp_path, doc, f"{stem}.json")
    with pytest.raises(ShapeError) as exc:
        load_shape_file(path, n=n)
    msg = str(exc.value)
    assert path in msg
    for w in words:
        assert w in msg, (w, msg)
    # every command takes its shape argument through resolve(): same error
    with pytest.raises(ShapeError, match="shape|point|JSON|object"):
        resolve(path, n if n is not None else 3)


def test_missing_shape_file(tmp_path):
    path = str(tmp_path / "nowhere" / "missing.json")
    with pytest.raises(ShapeError) as exc:
        load_shape_file(path)
    assert path in str(exc.value)
    assert "no such shape file" in str(exc.value)
    with pytest.raises(ShapeError, match="no such shape file"):
        resolve(path, 10)


def test_points_exactly_at_robot_diameter_are_allowed(tmp_path):
    path = _write(tmp_path, {"points": [[0.0, 0.0], [0.03, 0.0], [0.0, 0.04]]})
    assert load_shape_file(path).n == 3


@pytest.mark.parametrize("n", [3, 4, 7, 10, 21, 28])
def test_random_achiral_shapes_are_lattice_animals_at_spacing_d(n):
    """random_achiral: N points d apart at least, each d from another (connected), their own mirror
    image (achiral, as BENCHMARK.md scores), and the same shapes for the same seed."""
    from swarmform.hil_sim.scoring import is_achiral
    from swarmform.hil_sim.templates import random_shapes

    shapes = random_shapes(n, 6, seed=11)
    assert [s.points.tolist() for s in shapes] == [s.points.tolist() for s in random_shapes(n, 6, seed=11)]
    assert len({tuple(np.round(s.points, 6).ravel()) for s in shapes}) > 1 or n <= 4
    for s in shapes:
        dist = s.distances + np.eye(n)
        assert s.n == n and dist.min() > DEFAULT.d - 1e-9 and is_achiral(s.points)
        near = np.isclose(s.distances, DEFAULT.d)
        seen, todo = {0}, [0]
        while todo:  # one connected piece over the d-apart pairs
            for j in np.flatnonzero(near[todo.pop()]):
                if int(j) not in seen:
                    seen.add(int(j))
                    todo.append(int(j))
        assert len(seen) == n
