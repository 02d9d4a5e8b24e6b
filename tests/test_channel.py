"""The shared channel (hil_sim/channel.py, the presets of spec/channel.py): airtime, carrier sense and
backoff, collisions lost for everyone, late frames, unsent frames, the receive queue; both radio forms
take it from the same draws; and the commands take --channel."""

from __future__ import annotations

import numpy as np
import pytest
from test_radio import R, _line, forms_agree

from swarmform.hil_sim import channel as C
from swarmform.hil_sim.radio import DESIGN_WIRE_BYTES, RadioConfig, in_range
from swarmform.spec import channel as S

ONE_M = S.CHANNELS["espnow-1m"]


def _tick(ch, pos, backoff, lost=None, wire=DESIGN_WIRE_BYTES):
    pos = np.asarray(pos, dtype=np.float64)
    e, n = pos.shape[:2]
    lost = np.zeros((e, 2, n, n), dtype=bool) if lost is None else lost
    return C.simulate(ch, np.asarray(backoff), in_range(pos, R), C.kept_neighbours(pos, R), lost, wire)


def test_airtime_matches_the_standards_figures():
    """802.11b: 192 us of long preamble and PLCP header, then 8 us a byte at 1 Mbit/s; 802.11g at
    6 Mbit/s: 20 us, 4 us symbols of 24 bits (SERVICE 16 + tail 6 bits), 6 us signal extension."""
    assert ONE_M.airtime_us(100) == pytest.approx(192 + (43 + 100) * 8)
    six = S.CHANNELS["espnow-6m"]
    assert six.airtime_us(100) == pytest.approx(20 + 4 * np.ceil((16 + 8 * 143 + 6) / 24) + 6)
    assert ONE_M.difs_us == 50 and six.difs_us == 28 and (ONE_M.cw_min, six.cw_min) == (31, 15)
    # the figures: 3.49 ms a robot and tick at 1 Mbit/s for today's two frames (mean access)
    per_robot = sum(ONE_M.mean_access_us() + ONE_M.airtime_us(b) for b in DESIGN_WIRE_BYTES)
    assert per_robot == pytest.approx(3490, abs=10)
    with pytest.raises(ValueError, match="espnow-1m"):
        S.channel("wifi")


def test_two_boards_share_the_channel_without_loss():
    """Two boards in range: one frame after the other, each heard on time by the other."""
    res = _tick(ONE_M, _line(2, 0.05), np.zeros((1, 2, 2), dtype=int))
    assert not res.lost[0][:, [0, 1], [1, 0]].any() and not res.late.any()
    assert res.collided[0] == 0 and res.unsent[0] == 0
    frames = 2 * sum(ONE_M.airtime_us(b) for b in DESIGN_WIRE_BYTES)
    assert res.busy_us[0] == pytest.approx(frames)


def test_frames_that_start_in_the_same_slot_are_lost_for_everyone():
    """Turns off (a team whose ids share one turn: N above what fits), equal backoffs: all collide."""
    n = 3
    pos = _line(n, 0.04)
    ch = S.Channel("test", "no turns", 1e6, False, 192.0, 20.0, 10.0, 0, "WIFI_PHY_RATE_1M_L")
    res = _tick(ch, pos, np.zeros((1, 2, n), dtype=int), wire=(240, 240))
    # with CWmin 0 every layer-0 frame starts in its turn's first slot; turns are spaced a frame
    # apart, so the frames do not overlap: none collides
    assert res.collided[0] == 0
    # the same frames all handed over at once (one turn for the team) collide, and reach no one
    one_turn = S.Channel("test", "one turn", 1e6, False, 192.0, 20.0, 10.0, 0, "WIFI_PHY_RATE_1M_L")
    orig = S.offsets_us
    try:
        S.offsets_us = lambda ch, n, wire: [[0.0] * n, [0.0] * n]
        res = _tick(one_turn, pos, np.zeros((1, 2, n), dtype=int), wire=(240, 240))
    finally:
        S.offsets_us = orig
    assert res.collided[0] == 2 * n and res.lost[0][:, ~np.eye(n, dtype=bool)].all()


def test_a_crowded_channel_makes_frames_late_and_leaves_some_unsent():
    """At 1 Mbit/s with frames of 240 B, 60 boards need 60 x 2.4 ms a layer: far past a 40 ms window."""
    n = 60
    pos = np.random.default_rng(1).uniform(0, 0.3, (1, n, 2))
    rng = np.random.default_rng(2)
    res = _tick(ONE_M, pos, rng.integers(0, 32, (1, 2, n)), wire=(240, 240))
    hear = in_range(pos, R)[0]
    assert (res.late[0] & hear).any() and res.unsent[0] > 0
    assert res.busy_us[0] <= C.TICK_US
    # a frame never sent reaches no one
    assert not (res.late[0] & res.lost[0]).any()


def test_the_receive_queue_drops_what_a_busy_loop_cannot_take():
    """At 24 Mbit/s board 0's kept neighbours (ids 1-16, close by) have the round's early turns: it
    computes stage b while the 23 robots farther out but in range send theirs, more than QUEUE in the
    stage's 5 ms.  Only board 0's queue overflows: the others' kept neighbours take the whole round."""
    n = 40
    rng = np.random.default_rng(3)
    ring = np.stack([np.cos(np.linspace(0, 6.2, 23)), np.sin(np.linspace(0, 6.2, 23))], -1) * 0.15
    pos = np.concatenate([[[0.0, 0.0]], rng.uniform(-0.02, 0.02, (16, 2)), ring])[None]
    res = _tick(S.CHANNELS["espnow-24m"], pos, rng.integers(0, 16, (1, 2, n)), wire=(20, 20))
    dropped = res.lost[0] & ~res.late[0] & in_range(pos, R)[0][None]
    assert res.queue_dropped[0] > 0 and dropped[0, 17:, 0].sum() >= 23 - C.QUEUE - 2


def test_both_radio_forms_take_the_channel_from_the_same_draws():
    """BatchedRadio (E episodes a tick) and Radio (one broadcast at a time, the runtime's) deliver the
    same copies on a shared channel, late ones included, and count the same channel figures."""
    cfg = RadioConfig(loss=0.1, channel="espnow-1m", wire_bytes=(200, 160))
    batched, radios = forms_agree(cfg, 30, 5, np.random.default_rng(0).uniform(0, 0.25, (6, 2, 30, 2)))
    assert [radio.channel for radio in radios] == batched.channel
    assert sum(c["collided"] for c in batched.channel) > 0


def test_an_ideal_channel_changes_no_draw():
    cfg = RadioConfig(loss=0.2)
    assert not cfg.shared and RadioConfig(channel="espnow-6m").shared and not RadioConfig().shared
    with pytest.raises(ValueError, match="channel 'x'"):
        RadioConfig(channel="x")


def test_eval_on_a_channel_reports_it_per_shape(tmp_path, capsys):
    """`swarmform eval --channel espnow-1m`: each shape's JSON row carries the channel's figures."""
    import json

    from swarmform.cli import main

    out = tmp_path / "e.json"
    assert main(["eval", "--model", "models/n10.pt", "--shape", "triangular", "--seeds", "1",
                 "--episodes", "2", "--horizon", "5", "--channel", "espnow-1m", "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    ch = row["channel"]
    assert set(ch) == {"utilisation", "collided", "unsent", "late", "queue_dropped"}
    assert 0 < ch["utilisation"] < 100 and ch["unsent"] == 0
    capsys.readouterr()
    assert main(["eval", "--model", "models/n10.pt", "--shape", "triangular", "--seeds", "1",
                 "--episodes", "1", "--horizon", "2", "--channel", "espnow-1m", "--clock", "free"]) == 2
    assert "--channel espnow-1m" in capsys.readouterr().err


def test_run_refuses_a_channel_off_lockstep(capsys):
    from swarmform.cli import main

    assert main(["run", "--boards", "10", "--model", "models/n10.pt", "--backend", "torch", "--channel",
                 "espnow-1m", "--clock", "free"]) == 2
    assert "lockstep" in capsys.readouterr().err


def test_a_run_on_a_channel_carries_the_export_frames(n10_export):
    from pathlib import Path

    from swarmform.runtime.commands import frame_bytes
    from swarmform.spec.link_timing import message_wire_bytes

    q16 = (message_wire_bytes(0, 32, 2), message_wire_bytes(1, 32, 2))
    f32 = (message_wire_bytes(0, 32, 4), message_wire_bytes(1, 32, 4))
    assert frame_bytes("native", n10_export("int8")) == q16
    assert frame_bytes("onnx", n10_export("int8")) == f32  # its boards' stages are the host's, in float
    assert frame_bytes("torch", Path("models/n10.pt")) == f32


@pytest.mark.parametrize("preset,elem", [("espnow-1m", 2), ("espnow-6m", 2), ("espnow-24m", 4)])
def test_the_ports_turns_are_the_models(tmp_path, preset, elem):
    """ports/common/channel_turns.c (what the esp32 port waits and holds) equals spec/channel.py (what
    hil_sim/channel.py simulates), for every team size and id, at the export's frame size."""
    import ctypes

    from tools import require

    from swarmform.firmware import ROOT as FIRMWARE
    from swarmform.spec.link_timing import message_wire_bytes
    from swarmform.toolchain.host import compile_shared

    require("gcc")
    (tmp_path / "policy_model.h").write_text(f"#define POLICY_MSG_ELEM_BYTES {elem}\n")
    tag = preset.upper().replace("-", "_")
    lib = ctypes.CDLL(str(compile_shared([FIRMWARE / "ports" / "common" / "channel_turns.c"],
                                         [tmp_path, FIRMWARE / "ports" / "common"], f"turns_{tag}_{elem}",
                                         (f"-DSWARMFORM_CHANNEL_{tag}",))))
    for fn in ("channel_window_us", "channel_hold_us", "channel_layer1_round_us"):
        getattr(lib, fn).restype = ctypes.c_uint32
    ch, wire = S.CHANNELS[preset], (message_wire_bytes(0, 32, elem), message_wire_bytes(1, 32, elem))
    for n in (3, 10, 21, 28, 50, 100, 254):
        assert [lib.channel_window_us(layer, n) for layer in (0, 1)] == list(S.windows_us(ch, n, wire))
        assert lib.channel_layer1_round_us(n) == S.layer1_round_us(ch, n, wire)
        offsets = S.offsets_us(ch, n, wire)
        for layer in (0, 1):
            assert [lib.channel_hold_us(layer, n, i) for i in range(n)] == offsets[layer], (n, layer)


def test_the_channel_bench_prints_a_row_per_preset_and_size(capsys):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("bench_channel", Path("bench/channel.py"))
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--n", "10", "--episodes", "1", "--ticks", "2"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.startswith("espnow")]
    assert [r[0] for r in rows] == list(S.CHANNELS) and all(r[1] == "10" for r in rows)
    assert all(0 < float(r[2]) < 100 and 0 <= float(r[-1]) <= 1 for r in rows)
