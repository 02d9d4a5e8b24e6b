"""Target shapes: the four benchmark templates for any N >= 3, and user shapes from JSON files.

A template is only ever used through its distance matrix D[k, l] = ||q_k - q_l|| (what robots know)
and, by the scorer, through its points.  Points are centred on their centroid.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarmform.spec.errors import InputError
from swarmform.spec.world import DEFAULT

BUILTIN = ("triangular", "hexagonal", "circular", "rectangular")

# BENCHMARK.md's hexagonal templates for the reference team sizes, in units of d.
_HEX_FIXED = {
    10: [(-0.5, 1.7321), (0.5, 1.7321), (-1.0, 0.866), (1.0, 0.866), (-0.5, 0.0), (0.5, 0.0),
         (-1.0, -0.866), (1.0, -0.866), (-0.5, -1.7321), (0.5, -1.7321)],
    21: [(-1.3571, 2.5981), (-0.3571, 2.5981), (-1.8571, 1.7321), (0.1429, 1.7321), (1.1429, 1.7321),
         (-1.3571, 0.866), (-0.3571, 0.866), (1.6429, 0.866), (2.6429, 0.866), (-1.8571, 0.0),
         (0.1429, 0.0), (1.1429, 0.0), (-1.3571, -0.866), (-0.3571, -0.866), (1.6429, -0.866),
         (2.6429, -0.866), (-1.8571, -1.7321), (0.1429, -1.7321), (1.1429, -1.7321),
         (-1.3571, -2.5981), (-0.3571, -2.5981)],
    28: [(-1.299, 2.5), (0.433, 2.5), (2.1651, 2.5), (-2.1651, 2.0), (-0.433, 2.0), (1.299, 2.0),
         (-2.1651, 1.0), (-0.433, 1.0), (1.299, 1.0), (3.0311, 1.0), (-3.0311, 0.5), (-1.299, 0.5),
         (0.433, 0.5), (2.1651, 0.5), (-3.0311, -0.5), (-1.299, -0.5), (0.433, -0.5), (2.1651, -0.5),
         (-2.1651, -1.0), (-0.433, -1.0), (1.299, -1.0), (3.0311, -1.0), (-2.1651, -2.0),
         (-0.433, -2.0), (1.299, -2.0), (-1.299, -2.5), (0.433, -2.5), (2.1651, -2.5)],
}


class ShapeError(InputError):
    """A shape name or shape file that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class Template:
    name: str
    points: np.ndarray  # (N, 2) metres, centred

    @property
    def n(self) -> int:
        return len(self.points)

    @property
    def distances(self) -> np.ndarray:
        diff = self.points[:, None, :] - self.points[None, :, :]
        return np.sqrt((diff**2).sum(-1))

    @property
    def label(self) -> str:
        """Benchmark name: the thesis calls the circle 'large circular' from N = 21 on."""
        if self.name == "circular" and self.n >= 21:
            return "large circular"
        return self.name


def _centre(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    return p - p.mean(axis=0)


def triangular(n: int, d: float = DEFAULT.d) -> np.ndarray:
    pts = []
    r = 0
    while len(pts) < n:
        for j in range(r + 1):
            if len(pts) < n:
                pts.append(((j - r / 2) * d, -r * math.sqrt(3) / 2 * d))
        r += 1
    return _centre(pts)


def circular(n: int, d: float = DEFAULT.d) -> np.ndarray:
    radius = d / (2 * math.sin(math.pi / n))
    a = 2 * math.pi * np.arange(n) / n
    return _centre(np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1))


def grid_shape(n: int) -> tuple[int, int]:
    """rows x cols, the most square factorisation with rows <= cols (2x5, 3x7, 4x7; prime -> 1 x N)."""
    rows = max(r for r in range(1, int(math.isqrt(n)) + 1) if n % r == 0)
    return rows, n // rows


def rectangular(n: int, d: float = DEFAULT.d) -> np.ndarray:
    rows, cols = grid_shape(n)
    pts = [(c * d, -r * d) for r in range(rows) for c in range(cols)]
    return _centre(pts)


def hexagonal(n: int, d: float = DEFAULT.d) -> np.ndarray:
    if n in _HEX_FIXED:
        return _centre(np.array(_HEX_FIXED[n]) * d)
    # Honeycomb of flat-topped hexagons with edge 1 (vertices of a cell at angles 0, 60, ... deg);
    # the cell around the origin is the one whose nearest vertices we take.
    reach = int(math.ceil(math.sqrt(n))) + 2
    verts = set()
    for a in range(-reach, reach + 1):
        for b in range(-reach, reach + 1):
            cx, cy = 1.5 * a, math.sqrt(3) * (b + a / 2)
            for k in range(6):
                t = math.pi / 3 * k
                verts.add((round(cx + math.cos(t), 9), round(cy + math.sin(t), 9)))

    def key(v):
        ang = math.atan2(v[1], v[0]) % (2 * math.pi)
        return (round(math.hypot(*v), 6), round(ang, 9))

    chosen = sorted(verts, key=key)[:n]
    return _centre(np.array(chosen) * d)


_BUILDERS = {"triangular": triangular, "hexagonal": hexagonal, "circular": circular,
             "rectangular": rectangular}


# the six neighbours of a triangular-lattice site in axial coordinates (i, j): x = (i + j / 2) d,
# y = j sqrt(3) / 2 d, so neighbours are d apart and the lattice is its own mirror image in x = 0
_HEX_STEPS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, -1), (-1, 1))


def random_achiral(n: int, rng: np.random.Generator, d: float = DEFAULT.d) -> np.ndarray:
    """N points of the triangular lattice of spacing d, connected, and their own mirror image in the
    y axis (so achiral: BENCHMARK.md scores no reflection): a lattice animal grown from the origin
    one site (on the axis) or one mirror pair at a time, each at a random free site next to it.

    Random shapes of this kind are what `swarmform train --random-shapes` adds to the templates."""
    mirror = lambda s: (-s[0] - s[1], s[1])  # noqa: E731  (i, j) -> the site at -x
    for _ in range(100):  # a rare dead end (one point left, no free site on the axis): start again
        have = {(0, 0)}
        while len(have) < n:
            free = sorted({(i + a, j + b) for i, j in have for a, b in _HEX_STEPS} - have)
            if n - len(have) == 1:
                free = [f for f in free if mirror(f) == f]
            if not free:
                break
            f = free[int(rng.integers(len(free)))]
            have |= {f, mirror(f)}
        if len(have) == n:
            pts = [((i + j / 2) * d, j * math.sqrt(3) / 2 * d) for i, j in sorted(have)]
            return _centre(pts)
    raise RuntimeError(f"no achiral lattice shape of {n} points found")  # pragma: no cover


def random_shapes(n: int, count: int, seed: int, d: float = DEFAULT.d) -> list[Template]:
    """`count` random achiral shapes of N points (random_achiral), reproducible from `seed`."""
    rng = np.random.default_rng([seed, n, 0x5A])
    return [Template(f"random-{seed}-{k}", random_achiral(n, rng, d)) for k in range(count)]


def builtin(name: str, n: int) -> Template:
    if n < 3:
        raise ShapeError(f"team size N={n}: the world needs N >= 3")
    if name not in _BUILDERS:
        raise ShapeError(f"unknown shape {name!r}: expected one of {', '.join(BUILTIN)}, 'all', "
                         "or a path to a JSON file {\"name\":..,\"points\":[[x,y],...]}")
    return Template(name, _BUILDERS[name](n))


def validate_points(points, where: str, n: int | None = None) -> np.ndarray:
    """Check user points; raise ShapeError naming `where` and the problem."""
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{where}: 'points' must be a list of [x, y] numbers ({exc})") from None
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"{where}: 'points' must be a list of [x, y] pairs, got shape {p.shape}")
    if len(p) < 3:
        raise ShapeError(f"{where}: a shape needs at least 3 points, got {len(p)}")
    bad = np.where(~np.isfinite(p).all(axis=1))[0]
    if len(bad):
        raise ShapeError(f"{where}: point {int(bad[0])} is not finite: {p[bad[0]].tolist()}")
    diff = p[:, None] - p[None]
    dist = np.sqrt((diff**2).sum(-1)) + np.eye(len(p)) * 1e9
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    if dist[i, j] < DEFAULT.contact_dist:
        raise ShapeError(f"{where}: points {min(i, j)} and {max(i, j)} are {dist[i, j]:.4f} m apart, "
                         f"closer than the robot diameter {DEFAULT.contact_dist:.3f} m")
    if n is not None and len(p) != n:
        raise ShapeError(f"{where}: the shape has {len(p)} points but the team has --n {n}")
    return p


def load_shape_file(path: str | Path, n: int | None = None) -> Template:
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ShapeError(f"{path}: no such shape file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ShapeError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(doc, dict) or "points" not in doc:
        raise ShapeError(f"{path}: expected an object {{\"name\": .., \"points\": [[x, y], ...]}}")
    name = doc.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise ShapeError(f"{path}: 'name' must be a non-empty string")
    return Template(name, _centre(validate_points(doc["points"], str(path), n)))


def resolve(spec: str, n: int) -> list[Template]:
    """A shape argument as every command takes it: a builtin name, 'all', or a JSON file path."""
    if spec == "all":
        return [builtin(s, n) for s in BUILTIN]
    if spec in _BUILDERS:
        return [builtin(spec, n)]
    if spec.endswith(".json") or Path(spec).exists():
        return [load_shape_file(spec, n)]
    return [builtin(spec, n)]  # raises with the list of valid names
