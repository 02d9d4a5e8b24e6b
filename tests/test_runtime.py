"""The runtime (issue 6): the world server and its radio, the boards' slot handshake, boards over Zenoh in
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


# ---- slots without an oracle: the boards' own handshake ------------------------------------------
@pytest.fixture(scope="module")
def board_lib_f32(n10_export):
    from swarmform.toolchain.board_lib import native_lib

    return native_lib(n10_export("f32"))


def _boards(lib, n: int, z0: list[float]):
    from swarmform.runtime.handshake_relay import start_frames
    from swarmform.toolchain.board_lib import Board

    boards = [Board(lib, i, 50) for i in range(n)]
    for i, b in enumerate(boards):
        for w in start_frames(n, i, [z0[i], 0.0, 0.0, 0.0], np.zeros((n, 2)), 0):
            b.feed(w, 0)
    return boards


@pytest.mark.parametrize("n", [10, 28, 64])
def test_the_boards_rank_latents_within_diameter_plus_one_rounds(board_lib_f32, n):
    """No loss: every board's C claims the rank of its code, final, within the start graph's
    diameter + 1 rounds and without one round timeout (every round ends when its neighbours sent)."""
    from swarmform.runtime.handshake_relay import relay_handshake

    for e in range(3):
        st = sample_episode(n, 11, e)
        adj = _graph(st.pos)
        run_ = relay_handshake(_boards(board_lib_f32, n, st.z[:, 0].tolist()), adj)
        diameter = int(shortest_path(adj, unweighted=True).max())
        assert run_.claims == slots_from_latents(st.z).tolist() and run_.finished
        assert run_.rounds <= diameter + 1 and run_.steps <= diameter + 2


def test_a_team_short_of_a_robot_still_claims_distinct_slots(board_lib_f32):
    """Robot 3 of 5 never comes: no table ever completes, every board claims provisionally at
    round 2N + 2, and as the codes of the four present spread they rank the same four, so the
    claims are distinct (0..3) though none is final."""
    from swarmform.runtime.handshake_relay import relay_handshake

    z = [0.3, -1.0, 2.0, 0.9, -0.2]
    hear = np.zeros((5, 5), dtype=bool)
    for a, b in ((0, 1), (1, 2), (2, 4), (4, 0)):
        hear[a, b] = hear[b, a] = True
    boards = _boards(board_lib_f32, 5, z)
    run_ = relay_handshake(boards[:3] + [boards[4]], hear[np.ix_([0, 1, 2, 4], [0, 1, 2, 4])], max_steps=600)
    claims = run_.claims
    assert sorted(claims) == [0, 1, 2, 3] and not any(r["finished"] for r in run_.reports)
    assert all(r["provisional"] for r in run_.reports)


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

    server = EpisodeServer(builtin("hexagonal", 28), 4, 1, 10)
    server.step(np.full((28, 2), 0.5))
    for s in server.sense_all():
        ref = P.encode("SENSE", {"tick": 9, "vel_body": [float(v) for v in s.vel_body], "nbr": [
            {"id": int(j), "rel_pos": [float(x) for x in s.rel_pos[r]],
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
    checked = 0
    for j, wire in heard:
        name, v = P.decode(wire)
        i = v["sender"]  # a robot's id on the wire is its index
        if name == "HANDSHAKE":  # before the first tick: the robots stand at their start
            assert np.linalg.norm(pos[0][i] - pos[0][j]) < DEFAULT.r_comm
            continue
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


def test_a_wrong_claim_is_kept_not_corrected(f32):
    """With every handshake chunk lost, each board knows only its own code and claims slot 0,
    provisionally (round 2N + 2 = 8, 1.6 s of 0.2 s round timeouts), and floods on: the world waits
    for final claims until its flood timeout (12 s, so a slow machine still sees them), then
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
