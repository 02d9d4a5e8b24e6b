"""Episode starts: positions, headings, latent codes and slots, one numpy generator per episode.

Episode e of seed s is drawn from SeedSequence([s, e]) alone, so it is the same episode whether it
is simulated in a batch of 1024, on its own, or by the runtime's world server for real boards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import connected_components

from swarmform.spec.world import DEFAULT, WorldConfig

_CANDIDATES = 32  # rejection-sampling draws per vectorised attempt


@dataclass(frozen=True)
class EpisodeStart:
    pos: np.ndarray  # (N, 2)
    heading: np.ndarray  # (N,) in (-pi, pi]
    z: np.ndarray  # (N, latent_dim)
    slot: np.ndarray  # (N,) int, a permutation of 0..N-1


def slots_from_latents(z: np.ndarray) -> np.ndarray:
    """rho_i = 0-based rank of z_i[0] among the team, as the float32 a board is told it (EPISODE)
    and ranks in its handshake (firmware/core/handshake.c); ties by index."""
    order = np.argsort(np.asarray(z[..., 0], dtype=np.float32), axis=-1, kind="stable")
    return np.argsort(order, axis=-1, kind="stable")


def is_connected(pos: np.ndarray, r_comm: float = DEFAULT.r_comm) -> bool:
    diff = pos[:, None, :] - pos[None, :, :]
    adj = (diff**2).sum(-1) < r_comm**2
    ncomp, _ = connected_components(adj, directed=False)
    return ncomp == 1


def _place(n: int, rng: np.random.Generator, cfg: WorldConfig) -> np.ndarray:
    side = cfg.start_side(n)
    pos = np.empty((n, 2))
    for k in range(n):
        while True:
            cand = rng.uniform(-side / 2, side / 2, size=(_CANDIDATES, 2))
            if k == 0:
                pos[0] = cand[0]
                break
            d2 = ((cand[:, None, :] - pos[None, :k, :]) ** 2).sum(-1).min(axis=1)
            ok = np.nonzero(d2 >= cfg.start_min_gap**2)[0]
            if len(ok):
                pos[k] = cand[ok[0]]
                break
    return pos


def sample_episode(n: int, seed: int, episode: int, cfg: WorldConfig = DEFAULT) -> EpisodeStart:
    rng = np.random.default_rng(np.random.SeedSequence([seed, episode]))
    for _ in range(10_000):
        pos = _place(n, rng, cfg)
        if is_connected(pos, cfg.r_comm):
            break
    else:  # pragma: no cover - the square is sized so that this never happens for the benchmark
        raise RuntimeError(f"no connected start for N={n} after 10000 draws")
    heading = np.pi - rng.uniform(0.0, 2 * np.pi, size=n)  # uniform in (-pi, pi]
    z = rng.standard_normal((n, cfg.latent_dim))
    return EpisodeStart(pos, heading, z, slots_from_latents(z))


def sample_batch(n: int, seed: int, episodes: int, cfg: WorldConfig = DEFAULT,
                 first_episode: int = 0) -> EpisodeStart:
    """Episodes first_episode .. first_episode + episodes - 1 of `seed`, stacked on a leading axis."""
    eps = [sample_episode(n, seed, first_episode + e, cfg) for e in range(episodes)]
    return EpisodeStart(*(np.stack([getattr(s, f) for s in eps]) for f in
                          ("pos", "heading", "z", "slot")))
