"""The batched slot handshake (trainer/handshake.py) against what handshake.h promises, and against a
one-board-at-a-time reading of it (tests/test_handshake.py holds it to the C boards)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from swarmform.hil_sim.radio import RadioConfig, handshake_lost, in_range
from swarmform.hil_sim.start import sample_batch, slots_from_latents
from swarmform.spec.protocol import HANDSHAKE_CHUNK, NO_CLAIM
from swarmform.spec.world import DEFAULT
from swarmform.trainer.handshake import HandshakeOutcome, run_handshake

SEED = 3
ROUND_STEPS = 4


def _team(n: int, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """(z0 float32 (E, N), hear (E, N, N)) of connected benchmark starts."""
    start = sample_batch(n, SEED, episodes)
    return start.z[..., 0].astype(np.float32), in_range(start.pos, DEFAULT.r_comm)


def _truth(z0: np.ndarray) -> np.ndarray:
    return slots_from_latents(z0[..., None])


def _radio(loss: float, n: int):
    return lambda e, k: handshake_lost(RadioConfig(loss=loss), n, SEED, e, k)


def _path(n: int) -> np.ndarray:
    hear = np.zeros((1, n, n), dtype=bool)
    hear[0, np.arange(n - 1), np.arange(1, n)] = True
    return hear | hear.transpose(0, 2, 1)


def test_lossless_connected_teams_all_take_their_rank_at_once():
    z0, hear = _team(10, 16)
    out = run_handshake(z0, hear, None, ROUND_STEPS, 100)
    assert out.right(_truth(z0)).all() and out.final.all() and not out.duplicates().any()
    assert (out.conflicts == 0).all() and (out.revisions == 0).all() and (out.provisional == 0).all()
    # no round ever waits for a timeout, so no episode runs past N rounds
    assert (out.steps <= 10).all()


def test_a_path_of_five_finishes_from_the_middle_out():
    # after step s's deliveries board i knows i - s .. i + s: the middle is complete at step 2, its
    # neighbours at 3, the ends at 4 (each round completes at once: every neighbour heard at it)
    z0 = np.float32([[0.3, -1.0, 2.0, 0.1, -0.5]])
    out = run_handshake(z0, _path(5), None, 1000, 100)
    assert out.steps.tolist() == [5]
    assert out.rounds.tolist() == [[4, 3, 2, 3, 4]]
    assert out.slot.tolist() == [[3, 0, 4, 2, 1]] and out.final.all()
    # rounds 0-2: all five send; step 3: four sends and the middle's answer to the two heard not
    # done; step 4: the ends finish, boards 1 and 3 answer them
    assert out.frames.tolist() == [5 + 5 + 5 + 5 + 4]


def test_one_robot_claims_slot_zero_at_its_first_poll():
    out = run_handshake(np.float32([[1.5]]), np.zeros((1, 1, 1), dtype=bool), None, 1, 10)
    assert out.slot.tolist() == [[0]] and out.final.all() and out.steps.tolist() == [1]


def test_ties_in_float32_go_by_robot_id():
    z0 = np.float32([[1.0, 1.0 + 1e-9, 0.5]])  # the first two are one float32
    hear = ~np.eye(3, dtype=bool)[None]
    assert run_handshake(z0, hear, None, 1, 20).slot.tolist() == [[1, 2, 0]]


def test_lossy_radio_still_gives_every_board_its_rank():
    z0, hear = _team(10, 6)
    out = run_handshake(z0, hear, _radio(0.5, 10), ROUND_STEPS, 2000)
    assert out.right(_truth(z0)).all() and out.final.all() and (out.steps < 2000).all()


def test_same_draws_same_handshake():
    z0, hear = _team(10, 4)
    a, b = (run_handshake(z0, hear, _radio(0.5, 10), ROUND_STEPS, 2000) for _ in range(2))
    for field in HandshakeOutcome.__dataclass_fields__:
        assert np.array_equal(getattr(a, field), getattr(b, field)), field


def test_each_loss_table_is_drawn_once():
    z0, hear = _team(10, 3)
    asked = []
    radio = _radio(0.5, 10)
    out = run_handshake(z0, hear, lambda e, k: asked.append((e, k)) or radio(e, k), ROUND_STEPS, 2000)
    assert len(asked) == len(set(asked)) > 0 and out.final.all()


def test_a_harsh_radio_gives_provisional_claims_that_conflict_and_are_repaired():
    # at 95 % loss and a one-step round timeout boards reach round 2N + 2 before their table is full
    z0, hear = _team(12, 8)
    out = run_handshake(z0, hear, _radio(0.95, 12), 1, 400)
    assert out.provisional.any() and out.conflicts.any() and out.revisions.any()
    assert out.right(_truth(z0)).all() and out.final.all()


def test_split_team_claims_provisionally_within_what_it_knows():
    pos = np.array([[[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [5.0, 0.0], [5.1, 0.0]]])
    z0 = np.float32([[0.4, -0.2, 1.3, 0.0, -3.0]])
    out = run_handshake(z0, in_range(pos, DEFAULT.r_comm), None, ROUND_STEPS, 60)
    assert not out.final.any() and out.steps.tolist() == [60]
    assert out.slot.tolist() == [[1, 0, 2, 1, 0]]  # ranks inside {0, 1, 2} and {3, 4}
    assert out.provisional.tolist() == [5] and out.duplicates().all() and out.revisions.tolist() == [0]


def test_a_hundred_robots_send_three_chunks_each_and_agree():
    z0, hear = _team(100, 2)
    out = run_handshake(z0, hear, None, ROUND_STEPS, 400)
    assert out.right(_truth(z0)).all() and out.final.all()
    assert (out.frames >= 100 * 3).all()  # every board's first complete send alone is three chunks


class _Board:
    """handshake.h's handshake_t, one board, in sets."""

    def __init__(self, i: int, key):
        self.i, self.key = i, key
        self.known, self.nbr, self.fresh, self.done, self.owed = {i}, set(), set(), set(), set()
        self.round_of: dict[int, int] = {}
        self.round = self.deadline = self.answers = self.conflicts = self.revisions = self.k = 0
        self.claim = NO_CLAIM
        self.started = self.finished = self.owe = self.provisional = False

    def rank(self) -> int:
        return sum(self.key(j) < self.key(self.i) for j in self.known)

    def take(self, j: int, ids: set, rnd: int, done: bool, claim: int) -> None:
        self.known |= ids
        self.conflicts += self.claim != NO_CLAIM and claim == self.claim
        self.nbr.add(j)
        self.fresh.add(j)
        self.round_of[j] = max(self.round_of.get(j, 0), rnd)
        if done:
            self.done.add(j)
            self.owed.discard(j)
        elif self.finished:
            self.owed.add(j)
            self.owe = True

    def poll(self, now: int, n: int, round_steps: int) -> list:
        most, complete = 2 * n + 2, len(self.known) == n
        round_complete = bool(self.nbr) and all(
            j in self.fresh and (j in self.done or self.round_of[j] >= self.round) for j in self.nbr)
        if not self.finished:
            if self.started and now - self.deadline < 0 and not round_complete and not complete:
                return []
            self.round += self.started
            self.started = True
            if complete or self.round >= most:
                rank = self.rank()
                self.revisions += self.claim != NO_CLAIM and rank != self.claim
                self.claim, self.provisional = rank, self.provisional or not complete
            self.finished = complete
        elif self.owe:
            self.owe = False
        elif self.owed and now - self.deadline >= 0 and self.answers < most:
            self.answers += 1
        else:
            return []
        self.deadline, self.fresh = now + round_steps, set()
        sent = []
        for lo in range(0, n, HANDSHAKE_CHUNK):
            ids = {j for j in self.known if lo <= j < lo + HANDSHAKE_CHUNK}
            if ids:
                sent.append((self.i, self.k, ids, self.round, self.finished, self.claim))
                self.k += 1
        return sent


def _one_board_at_a_time(z0: np.ndarray, hear: np.ndarray, lost, round_steps: int, max_steps: int) -> dict:
    n = len(z0)
    boards = [_Board(i, lambda j: (z0[j], j)) for i in range(n)]
    in_flight, steps = [], max_steps
    for s in range(max_steps):
        for j, k, ids, rnd, done, claim in in_flight:
            for r in np.flatnonzero(hear[j] & ~lost(k)[j]):
                boards[r].take(j, ids, rnd, done, claim)
        in_flight = [chunk for b in boards for chunk in b.poll(s, n, round_steps)]
        if all(b.finished for b in boards):
            steps = s + 1
            break
    return dict(slot=[b.claim if b.claim != NO_CLAIM else b.rank() for b in boards],
                final=[b.finished for b in boards], rounds=[b.round for b in boards], steps=steps,
                conflicts=sum(b.conflicts for b in boards), revisions=sum(b.revisions for b in boards),
                provisional=sum(b.provisional for b in boards), frames=sum(b.k for b in boards))


# (12, 8, 0.95, 1): the harsh radio above (conflicts, revisions); split: two halves that never complete
@pytest.mark.parametrize("n, episodes, loss, round_steps, split", [
    (10, 4, 0.5, ROUND_STEPS, False), (12, 8, 0.95, 1, False), (12, 2, 0.8, ROUND_STEPS, True),
    (60, 1, 0.3, ROUND_STEPS, False)])
def test_batched_equals_one_board_at_a_time(n, episodes, loss, round_steps, split):
    z0, hear = _team(n, episodes)
    if split:
        hear[:, : n // 2, n // 2:] = hear[:, n // 2:, : n // 2] = False
    radio = _radio(loss, n)
    out = run_handshake(z0, hear, radio, round_steps, 300)
    for e in range(episodes):
        lost = lru_cache(None)(lambda k, e=e: radio(e, k))
        want = _one_board_at_a_time(z0[e], hear[e], lost, round_steps, 300)
        got = {field: getattr(out, field)[e].tolist() for field in want}
        assert got == want, e
