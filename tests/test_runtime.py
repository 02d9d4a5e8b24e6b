"""The runtime (issue 6): the world server and its radio, the slot flood, boards over Zenoh in
lockstep and realtime, faults, and the commands.  Everything runs on loopback (a router inside the
test process on a free port) and every wait is bounded."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from scipy.sparse.csgraph import shortest_path
from tools import HANG_GUARD_S

from swarmform.hil_sim.server import EpisodeServer, Radio, RadioConfig
from swarmform.hil_sim.start import sample_episode, slots_from_latents
from swarmform.hil_sim.templates import builtin
from swarmform.runtime import slots as S
from swarmform.runtime.engine import open_engine
from swarmform.runtime.local import run_local
from swarmform.runtime.run import RunSpec, free_port, run
from swarmform.spec import protocol as P
from swarmform.spec.world import DEFAULT

N = 10
SHAPE = builtin("circular", N)


def _graph(pos: np.ndarray) -> np.ndarray:
    adj = ((pos[:, None] - pos[None]) ** 2).sum(-1) < DEFAULT.r_comm**2
    np.fill_diagonal(adj, False)
    return adj


# ---- slots without an oracle ------------------------------------------------------------------
@pytest.mark.parametrize("n", [10, 28, 64])
def test_flood_ranks_latents_within_diameter_plus_one_rounds(n):
    for e in range(4):
        st = sample_episode(n, 11, e)
        adj = _graph(st.pos)
        nbrs = [np.flatnonzero(adj[i]).tolist() for i in range(n)]
        slots, rounds = S.run_in_process(st.z[:, 0].tolist(), nbrs)
        assert slots == slots_from_latents(st.z).tolist()
        assert rounds <= int(shortest_path(adj, unweighted=True).max()) + 1


def test_flood_repairs_a_lost_final_broadcast():
    # a path 0 - 1 - 2: board 1 finishes first; its done message to 2 is lost, 2 asks again
    z = [0.3, -1.0, 2.0]
    b = [S.SlotFlood(i, z[i], 3, nb) for i, nb in enumerate([[1], [0, 2], [1]])]
    m = [x.outgoing() for x in b]
    b[1].receive(m[0])
    b[1].receive(m[2])
    b[0].receive(m[1])
    b[2].receive(m[1])
    for x in b:
        x.advance()
    done1 = b[1].outgoing()  # 1 knows all three: done
    assert b[1].finished and S.decode(done1)[2]
    b[0].receive(done1)  # ... and the copy to 2 is lost
    assert b[2].round_complete() is False
    reply = b[1].receive(b[2].outgoing())  # 2's next round reaches 1, which answers
    assert reply is not None
    b[2].receive(reply)
    assert len(b[2].known) == 3 and b[2].slot == 2


def test_a_provisional_claim_detects_its_conflict_and_repairs_it():
    """Every message lost until the boards pass max_rounds: each knows only its own code and claims
    slot 0, provisionally.  Then the radio comes back: each hears its own claim from a neighbour (a
    conflict detected), merges the codes that came with it, re-ranks, and ends final and right."""
    z = [0.3, -1.0, 2.0, 0.9, -0.2]
    nbrs = [[1], [0, 2], [1, 3], [2, 4], [3]]  # a path: the codes need 4 hops
    boards = [S.SlotFlood(i, z[i], 5, nb, max_rounds=2) for i, nb in enumerate(nbrs)]
    for _ in range(3):  # rounds 0..2 lost: at round 2 every board claims its rank among itself
        for b in boards:
            b.outgoing()
            b.advance()
    assert all(b.provisional and b.slot == 0 for b in boards)
    for _ in range(10):  # the radio is back
        air = [(i, b.outgoing() if not b.finished else b.repeat()) for i, b in enumerate(boards)]
        for i, m in air:
            for j in nbrs[i] if m is not None else ():
                reply = boards[j].receive(m)
                if reply is not None:
                    for k in nbrs[j]:
                        boards[k].receive(reply)
        for b in boards:
            b.advance()
        if all(b.finished for b in boards):
            break
    assert all(b.finished for b in boards)
    assert [b.slot for b in boards] == [2, 0, 4, 3, 1]  # the ranks of z
    assert sum(b.conflicts for b in boards) >= 4 and sum(b.revisions for b in boards) >= 4
    assert [b.revisions > 0 for b in boards] == [True, False, True, True, True]


def test_a_team_short_of_a_robot_still_claims_distinct_slots():
    """Robot 3 of 5 never comes: no table ever completes, every board claims provisionally at
    max_rounds, and as the codes of the four present spread they rank the same four, so the claims
    are distinct (0..3) though none is final."""
    z = [0.3, -1.0, 2.0, 0.9, -0.2]
    nbrs = [[1, 4], [0, 2], [1, 4], [], [0, 2]]
    present = [0, 1, 2, 4]
    slots, rounds, counts = S.run_lossy(z, nbrs, lambda i, k: [] if i == 3 else nbrs[i], give_up=30)
    assert rounds == 30 and counts["unfinished"] == 5  # robot 3's board too: it ran alone
    assert sorted(slots[i] for i in present) == [0, 1, 2, 3] and counts["provisional"] == 5


def test_a_finished_board_repeats_only_while_a_neighbour_is_not_done_and_boundedly():
    b = S.SlotFlood(0, 0.1, 2, [1], max_rounds=3)
    b.receive(S.encode(0, 1, False, {1: 0.5}))
    assert b.outgoing() and b.finished and b.repeat() is None  # no one heard not done since
    b.receive(S.encode(1, 1, False, {1: 0.5}))  # 1 did not get the done table
    assert [b.repeat() is not None for _ in range(4)] == [True, True, True, False]
    b.receive(S.encode(2, 1, True, {0: 0.1, 1: 0.5}))
    c = S.SlotFlood(0, 0.1, 2, [1])
    c.receive(S.encode(0, 1, False, {1: 0.5}))
    c.outgoing()
    c.receive(S.encode(1, 1, False, {1: 0.5}))
    c.receive(S.encode(1, 1, True, {0: 0.1, 1: 0.5}))  # 1 is done: nothing to repeat
    assert c.repeat() is None


class _Pub(list):
    put = list.append


def _flood_board(i, z0, n, nbrs, max_rounds):
    """runtime/board.py's BoardPeer around its SlotFlood, with its publishers and engine replaced
    by lists (no Zenoh): what it broadcasts, announces to the world, and feeds its engine."""
    from swarmform.runtime.board import BoardPeer

    b = BoardPeer.__new__(BoardPeer)
    b._flood_tx, b._status, fed = _Pub(), _Pub(), []
    b.engine = type("E", (), {"feed": lambda self, w, now: fed.append(P.decode(w)) if w else []})()
    b.dispatch = lambda frames: None
    b.skew, b.clock, b.flood_round_s, b.mode, b.waiting, b.frames_in = 0, None, 0.0, "lockstep", None, 0
    b.episode = {"episode": 0, "n": n, "z": [z0, 0.0, 0.0, 0.0], "points": [[k, 0.0] for k in range(n)]}
    b.flood, b.claim = S.SlotFlood(i, z0, n, nbrs, max_rounds), None
    b._flood_send()
    claims = lambda: [(m["slot"], m["final"]) for m in map(json.loads, b._status)]  # noqa: E731
    return b, claims, fed


def test_a_board_announces_a_provisional_claim_each_revision_and_the_final_one():
    """The board's side over the world's keys: the provisional claim at max_rounds (an EPISODE to
    the engine and a status), again with a new EPISODE when arriving codes revise it, then final;
    its first SENSE ends the flood."""
    b, claims, fed = _flood_board(1, 0.5, 3, [0, 2], max_rounds=1)
    assert claims() == []  # round 0: nothing claimed yet
    b.timers()  # round 0's timeout: round 1, past max_rounds, claims slot 0 on its own code alone
    assert claims() == [(0, False)] and fed[-1][1]["slot"] == 0
    b._on_flood(S.encode(3, 0, False, {0: 0.1}, claim=0))  # robot 0 claims 0 too: a conflict
    assert b.flood.conflicts == 1 and claims()[-1] == (1, False) and fed[-1][1]["q"] == [1.0, 0.0]
    b._on_flood(S.encode(3, 2, True, {0: 0.1, 1: 0.5, 2: 0.9}, claim=2))  # a complete table
    assert claims()[-1] == (1, True) and b.flood.finished and S.decode(b._flood_tx[-1])[2]
    assert len(claims()) == 3 and len(fed) == 3
    b.handle("sense", b"")  # (the stub engine takes an empty frame)
    assert b.flood is None  # the episode runs: later flood messages change nothing
    b._on_flood(S.encode(9, 0, False, {0: 0.7}, claim=0))
    assert len(claims()) == 3


def test_flood_rejects_a_truncated_message():
    msg = S.encode(0, 1, False, {1: 0.5, 2: -0.1})
    with pytest.raises(S.SlotError, match="from 1"):
        S.decode(msg[:-3])


# ---- the radio --------------------------------------------------------------------------------
def test_radio_reaches_only_robots_in_range_and_loses_reproducibly():
    st = sample_episode(28, 3, 0)
    r1 = Radio(RadioConfig(loss=0.3, latency=1, jitter=2), 28, 3, 0, DEFAULT.r_comm)
    r2 = Radio(RadioConfig(loss=0.3, latency=1, jitter=2), 28, 3, 0, DEFAULT.r_comm)
    r1.begin(5, st.pos)
    r2.begin(5, st.pos)
    adj = _graph(st.pos)
    heard = total = 0
    for i in range(28):
        got = r1.route(i, 0)
        assert got == r2.route(i, 0)  # the same draws whatever the order of arrival
        assert all(adj[i, j] for j, _ in got)
        assert all(1 <= d <= 3 for _, d in got)
        heard += len(got)
        total += int(adj[i].sum())
    assert 0.55 < heard / total < 0.85  # loss 0.3
    with pytest.raises(ValueError, match="probability"):
        RadioConfig(loss=1.5)


def test_the_world_packs_sense_frames_as_the_codec_does():
    from swarmform.runtime.wire_packing import sense_frame
    from swarmform.spec import protocol as P

    server = EpisodeServer(builtin("hexagonal", 28), 4, 1, 10)
    server.step(np.full((28, 2), 0.5))
    for s in server.sense_all():
        ref = P.encode("SENSE", {"tick": 9, "vel_body": [float(v) for v in s.vel_body], "nbr": [
            {"id": int(server.slots[j]), "rel_pos": [float(x) for x in s.rel_pos[r]],
             "rel_heading": float(s.rel_heading[r])} for r, j in enumerate(s.ids)]})
        assert sense_frame(9, s) == ref


# ---- boards over Zenoh ------------------------------------------------------------------------
def _spec(model, **kw) -> RunSpec:
    kw.setdefault("horizon", 60)
    return RunSpec(n=N, templates=[SHAPE], model=model, status=False, join_timeout_s=HANG_GUARD_S, **kw)


@pytest.fixture(scope="module")
def f32(n10_export):
    from tools import require

    require("gcc")
    return n10_export("f32")


@pytest.mark.parametrize("backend, loss, noisy", [("native", 0.0, False), ("native", 0.2, False),
                                                  ("native", 0.0, True), ("onnx", 0.0, False)])
def test_lockstep_over_zenoh_equals_the_in_process_team(f32, backend, loss, noisy):
    from swarmform.spec.world import SensorNoise

    noise = SensorNoise(0.002, 0.02, 0.02) if noisy else None
    ticks = 60 if backend == "native" else 30  # onnx boards are Python: about 1 ms a board-tick
    spec = _spec(f32, backend=backend, radio=RadioConfig(loss=loss), horizon=ticks, noise=noise)
    rr = run(spec)
    ep = rr.episodes[0]
    assert ep["slots_ok"] and ep["misses"] == 0 and ep["died"] == [] and rr.ticks == spec.horizon
    engines = [open_engine(backend, f32, i, spec.layer_timeout_ms) for i in range(N)]
    ref, st = run_local(EpisodeServer(SHAPE, 0, 0, spec.horizon, noise=noise, radio=RadioConfig(loss=loss)),
                        engines)
    assert st["slots_ok"]
    assert np.array_equal(rr.results[0].finals[0], ref.final)


def test_torch_boards_reproduce_the_batched_world(n10_export):
    """Torch boards over Zenoh vs the trainer's batched actor on the batched world, same seeds, tick
    by tick (tests/batched_reference.py): the batched world stepped with the boards' actions lands
    on the run's positions bit for bit, and every tick's action is the float64 batched actor's to
    within the board's float32 rounding as its GRU carries it, (t + 1) x 64 ulps.  Measured on an
    AMD EPYC (AVX2, no AVX-512): at most 0.16 of that bound (5.8e-5 by tick 100), 0.16 (5.9e-5)
    with ATEN_CPU_CAPABILITY=default.  (Closed-loop positions, the comparison before, moved with torch's
    kernels: 1.9e-6 at tick 100 here, 6.9e-7 with ATEN_CPU_CAPABILITY=default, 1.7e-7 on another
    CPU.)"""
    from batched_reference import follow_batched

    model = n10_export("f32") / "model.pt"
    actions, after = [], []

    def on_tick(server, row):  # after the world's step: the actions it applied, where it landed
        actions.append(server.world.last_action[0].numpy().copy())
        after.append(server.positions().copy())

    rr = run(_spec(model, backend="torch", horizon=100, safety=False, on_tick=on_tick))  # the policy raw
    assert len(actions) == 100 and np.array_equal(after[-1], rr.results[0].finals[0])
    follow_batched(model, SHAPE, actions, after)


def test_a_listening_board_never_hears_a_robot_out_of_range(f32, tmp_path):
    """Listen on every gateway's down key as its boards do, then check each delivery the radio made to
    a board against the positions the world routed at (its log)."""
    import json

    import zenoh

    from swarmform.runtime import gateway_batch as H
    from swarmform.runtime.session_config import config
    from swarmform.spec import protocol as P
    from swarmform.spec.keys import Keys

    port = free_port()
    spec = _spec(f32, listen=f"tcp/127.0.0.1:{port}", horizon=40, radio=RadioConfig(loss=0.1))
    heard = []
    box: dict = {}
    t = threading.Thread(target=lambda: box.update(rr=run(spec, log_path=str(tmp_path / "log.jsonl"))))
    t.start()
    deadline = time.monotonic() + HANG_GUARD_S  # hang guard
    s = None
    while s is None and time.monotonic() < deadline:
        try:
            s = zenoh.open(config("client", connect=[f"tcp/127.0.0.1:{port}"]))
        except zenoh.ZError:
            time.sleep(0.2)
    assert s is not None
    keys = Keys()

    def on(sample):  # a gateway's batch: each RX record's frame is fed to the boards it lists
        for kind, arg, body in H.records(sample.payload.to_bytes(), H.DOWN):
            if kind == H.RX:
                receivers, wire = H.rx_parts(arg, body)
                heard.extend((j, wire) for j in receivers)

    sub = s.declare_subscriber(keys.down("*"), on)
    t.join(timeout=HANG_GUARD_S)  # hang guard
    sub.undeclare()
    s.close()
    assert "rr" in box
    rows = [json.loads(x) for x in open(tmp_path / "log.jsonl")]
    pos = {r["tick"]: np.asarray(r["pos"]) for r in rows if "tick" in r}
    slot_of = slots_from_latents(sample_episode(N, 0, 0).z)
    robot_of_slot = np.argsort(slot_of)
    checked = 0
    for j, wire in heard:
        _, v = P.decode(wire)
        i = robot_of_slot[v["sender"]]
        p = pos[v["tick"]]
        assert np.linalg.norm(p[i] - p[j]) < DEFAULT.r_comm, (v["tick"], i, j)
        checked += 1
    assert checked > 40 * N  # the listener did hear the run (most ticks, most neighbours)


def test_loss_and_latency_run_to_the_end_and_report_a_score(f32):
    rr = run(_spec(f32, radio=RadioConfig(loss=0.2, latency=1)))
    ep = rr.episodes[0]
    assert rr.ticks == 60 and ep["misses"] == 0
    # late deliveries reach their boards before the next SENSE and are used there (board.c's cache)
    assert ep["late"] > 0 and ep["rejected"] == {}, ep["rejected"]
    assert np.isfinite(rr.results[0].metrics["match_d"])


def test_realtime_ticks_on_the_clock_and_counts_misses(f32):
    rr = run(_spec(f32, mode="realtime", rate=20.0, horizon=40))
    assert rr.ticks == 40
    assert rr.wall_s >= 40 / 20.0 * 0.9  # ticks follow the clock: never faster (slower is the load's)
    assert rr.episodes[0]["misses"] <= 40 * N


def test_a_killed_board_stops_its_robot_and_rejoins_next_episode(f32):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "swarmform.cli", "board", "--id", "9", "--connect", ep, "--model", str(f32),
           "--max-s", str(HANG_GUARD_S)]  # the board leaves by itself only if the test hangs
    procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    frozen = {}

    def on_tick(server, row):
        if server.episode == 0 and row["tick"] == 30:  # kill board 9 mid-episode, start a new one
            procs[0].kill()
            procs[0].wait(timeout=HANG_GUARD_S)
            procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        if server.episode == 0 and row["alive"] == N - 1:
            frozen.setdefault("heading", float(server.world.heading[0, 9]))
            frozen["last"] = float(server.world.heading[0, 9])

    spec = _spec(f32, listen=ep, external=(9,), episodes=2, horizon=120, on_tick=on_tick)
    try:
        rr = run(spec)
    finally:
        for p in procs:
            p.kill()
            p.wait(timeout=HANG_GUARD_S)
    first, second = rr.episodes
    assert [i for _, i in first["died"]] == [9] and first["ticks"] == 120
    assert frozen["heading"] == frozen["last"]  # a robot without a board does not turn (action 0)
    assert second["boards"] == N and second["died"] == [] and second["slots_ok"]


def test_run_command_errors_name_the_input(tmp_path):
    def cli(*a):
        return subprocess.run([sys.executable, "-m", "swarmform.cli", *a], capture_output=True, text=True,
                              timeout=HANG_GUARD_S)

    r = cli("run", "--boards", "10", "--model", str(tmp_path / "nope"))
    assert r.returncode == 2 and "nope" in r.stderr
    r = cli("run", "--boards", "10", "--model", "models/n10.pt")
    assert r.returncode == 2 and "export it first" in r.stderr
    r = cli("run", "--boards", "10", "--model", "models/n10.pt", "--backend", "torch", "--loss", "2")
    assert r.returncode == 2 and "probability" in r.stderr


def test_run_command_writes_eval_formats(f32, tmp_path):
    """`swarmform run` end to end: the table, --json and --dump-final as `swarmform eval` writes them
    (the dump re-scores with `swarmform score`), --plot, and --record's per-tick log."""
    import json

    out = {k: tmp_path / f"o.{k}" for k in ("json", "jsonl", "png", "log")}
    r = subprocess.run([sys.executable, "-m", "swarmform.cli", "run", "--boards", "6", "--shape", "hexagonal",
                        "--model", str(f32), "--horizon", "20", "--json", str(out["json"]),
                        "--dump-final", str(out["jsonl"]), "--plot", str(out["png"]),
                        "--record", str(out["log"])], capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert r.returncode == 0, r.stderr
    assert "native boards" in r.stdout and "slot handshake correct in 1/1" in r.stdout
    doc = json.loads(out["json"].read_text())
    assert doc["n"] == 6 and doc["rows"][0]["shape"].startswith("hexagonal")
    s = subprocess.run([sys.executable, "-m", "swarmform.cli", "score", str(out["jsonl"])],
                       capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert s.returncode == 0, s.stderr
    assert f"{doc['rows'][0]['match_d']:.3f}" in s.stdout  # the dump re-scores to the same match_d
    assert out["png"].stat().st_size > 1000
    rows = [json.loads(x) for x in out["log"].read_text().splitlines()]
    assert [r["tick"] for r in rows if "tick" in r] == list(range(20))


def test_the_flood_is_right_under_half_loss_and_its_losses_are_drawn_per_transmission():
    """bench/slots.py's flood on the world's radio: every claim right at loss 0.5 (20 episodes), and
    a lost answer is not lost again by construction (the k-th transmission draws as tick -1 - k)."""
    from swarmform.runtime.slots import run_lossy

    for e in range(20):
        srv = EpisodeServer(builtin("hexagonal", N), 0, e, 1, radio=RadioConfig(loss=0.5))
        nbrs = [srv.start_neighbours(i) for i in range(N)]
        hears = lambda i, k, srv=srv: [j for j, _ in srv.radio.route(i, 2, tick=-1 - k)]  # noqa: E731
        slots, rounds, counts = run_lossy([srv.latent(i)[0] for i in range(N)], nbrs, hears)
        assert slots == srv.slots.tolist() and rounds <= 2 * N + 2 and counts["provisional"] == 0
    srv = EpisodeServer(builtin("hexagonal", N), 0, 0, 1, radio=RadioConfig(loss=0.5))
    assert len({tuple(j for j, _ in srv.radio.route(0, 2, tick=-1 - k)) for k in range(12)}) > 1


def test_a_wrong_claim_is_kept_not_corrected(f32):
    """With every handshake message lost, each board knows only its own code and claims slot 0,
    provisionally (round 2N + 2 = 8, 4 s), and floods on: the world waits for final claims until its
    flood timeout (12 s: three times the claims' 4 s, so a slow machine still sees them), then
    records the mismatch, the duplicates and the provisional claims, corrects nothing, and runs the
    episode."""
    spec = RunSpec(n=3, templates=[builtin("triangular", 3)], model=f32, status=False, horizon=5,
                   radio=RadioConfig(loss=1.0), join_timeout_s=HANG_GUARD_S, flood_timeout_s=12.0)
    rr = run(spec)
    ep = rr.episodes[0]
    assert ep["slots_ok"] is False and ep["slot_duplicates"] == 2 and rr.ticks == 5
    assert ep["slots_provisional"] == 3 and ep["slot_revisions"] == 0
    assert sorted(ep["slot_mismatch"].values()) == [[0, 1], [0, 2]]  # [claimed, the world's rank]


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_a_switch_over_zenoh_equals_the_in_process_team(f32, loss):
    """`swarmform run --switch`: the SHAPE command into board 0, the relays through the world's
    radio (their own loss draws), and every board switching at the stated tick, the same over Zenoh
    as in one process (positions bit for bit), and reported alike."""
    from swarmform.runtime.switching import parse_switch

    start, switches = parse_switch("circular@0,triangular@40", N)
    spec = RunSpec(n=N, templates=[start], model=f32, status=False, join_timeout_s=HANG_GUARD_S,
                   switches=switches, horizon=70, radio=RadioConfig(loss=loss))
    rr = run(spec)
    ep = rr.episodes[0]
    (rep,) = ep["switches"]
    assert rep["boards_switched"] == N and rep["late_max"] == 0 and rep["command_tick"] == 20
    assert rr.results[0].template.name == "triangular"  # scored on the shape it ended on
    engines = [open_engine("native", f32, i, spec.layer_timeout_ms) for i in range(N)]
    ref, st = run_local(EpisodeServer(start, 0, 0, 70, radio=RadioConfig(loss=loss)), engines,
                        switches=switches)
    assert np.array_equal(rr.results[0].finals[0], ref.final)
    assert st["switches"][0]["switched"] == rep["switched"]
