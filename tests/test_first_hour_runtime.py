"""Issue 17, "a newcomer's first hour": runs and verifies that hung, buried their error in
tracebacks, exited with the wrong status, or summed a broken run up as a clean one.

Each test reproduces the reported symptom.  Hangs are guarded by generous subprocess timeouts (the
CI machine is slow and loaded), never by tight timing assertions."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from swarmform.cli import main

HANG_GUARD_S = 300  # a run that is still going after this hangs: the fixed ones end in seconds
SMALL = ["--shape", "circular", "--episodes", "1", "--horizon", "5"]


@pytest.fixture(scope="module")
def f32(n10_export):
    from tools import require

    require("gcc")
    return n10_export("f32")


def _broken(src: Path, tmp_path: Path, name: str, breaks) -> Path:
    out = tmp_path / name
    shutil.copytree(src, out)
    breaks(out)
    return out


def _cli(*args: str, timeout: float = HANG_GUARD_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarmform", *args], capture_output=True, text=True,
                          timeout=timeout)


# ---- 1. limits before anything starts; a dead worker ends the run ---------------------------------
def test_a_team_larger_than_the_wire_allows_is_refused_at_once(f32):
    """--boards 200 (then above TEAM_MAX 128) printed a worker's `RANGE ... team_size: 200 > 128`
    and never exited."""
    from swarmform.spec.limits import TEAM_MAX

    big = TEAM_MAX + 1
    r = _cli("run", "--boards", str(big), "--model", str(f32), *SMALL)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == (f"swarmform run: error: --boards {big}: a team has 3 to {TEAM_MAX} robots "
                                "(TEAM_MAX: an EPISODE frame's team_size is bounded by it)")


@pytest.mark.parametrize("args, says", [
    (["--boards", "10", "--external", "3,10"], "--external: indices [10]"),
    (["--boards", "10", "--workers", "0"], "--workers 0: must be >= 1"),
    (["--boards", "10", "--episodes", "0"], "--episodes 0: must be >= 1"),
    (["--boards", "10", "--horizon", "-1"], "--horizon -1: must be >= 1"),
    (["--boards", "10", "--rate", "0", "--mode", "realtime"], "--rate 0.0: must be > 0"),
    (["--boards", "10", "--deadline", "0"], "--deadline 0.0: must be > 0"),
    (["--boards", "10", "--seed", "-1"], "--seed -1: must be >= 0"),
])
def test_run_refuses_a_setting_out_of_range_before_any_board_starts(f32, capsys, args, says):
    rc = main(["run", "--model", str(f32), *SMALL, *args])  # the last of a repeated flag wins
    err = capsys.readouterr().err
    assert rc == 2, err
    assert says in err and err.count("\n") == 1 and "Traceback" not in err


_CRASHING_RUN = """
import sys
from pathlib import Path

from swarmform.hil_sim.templates import builtin
import swarmform.runtime.run as R

if __name__ == "__main__":
    R.check_model = lambda *a: None  # let the boards' workers meet the broken folder themselves
    spec = R.RunSpec(n=10, templates=[builtin("circular", 10)], model=Path(sys.argv[1]), horizon=5,
                     workers=2, status=False, join_timeout_s=1000)
    try:
        R.run(spec)
    except R.RunError as exc:
        print("RunError:", exc)
        sys.exit(2)
"""


def test_a_worker_that_dies_before_joining_ends_the_run_with_its_error(f32, tmp_path):
    """A worker failing at start left the world waiting the whole join timeout for its boards."""
    bad = _broken(f32, tmp_path, "no_h", lambda d: (d / "policy_model.h").unlink())
    script = tmp_path / "crashing_run.py"
    script.write_text(_CRASHING_RUN)
    r = subprocess.run([sys.executable, str(script), str(bad)], capture_output=True, text=True,
                       timeout=HANG_GUARD_S)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "board worker" in r.stdout and "died: ManifestError:" in r.stdout
    assert "policy_model.h: no such file" in r.stdout


def test_a_worker_killed_mid_episode_ends_the_run_naming_it(f32):
    """A worker that dies mid-run must end it with an error naming the worker, not go on (or wait)
    without its boards."""
    import multiprocessing as mp
    import os
    import signal

    from swarmform.hil_sim.templates import builtin
    from swarmform.runtime.run import RunSpec, WorkerError, run

    killed = []

    def kill_one(server, row):
        if row["tick"] == 2 and not killed:
            victim = mp.active_children()[0]
            os.kill(victim.pid, signal.SIGKILL)
            killed.append(victim.pid)

    spec = RunSpec(n=10, templates=[builtin("circular", 10)], model=f32, horizon=400, workers=2,
                   status=False, on_tick=kill_one)
    with pytest.raises(WorkerError) as exc:
        run(spec)
    assert f"pid {killed[0]}" in str(exc.value) and "killed by signal 9" in str(exc.value)


# ---- 2. the export folder checked up front --------------------------------------------------------
@pytest.mark.parametrize("backend, missing", [("native", "policy_model.h"), ("native", "policy_model.c"),
                                              ("native", "policy_contract.h"), ("onnx", "policy_b.onnx"),
                                              ("native", "manifest.json"), ("torch", "model.pt")])
def test_run_names_a_missing_export_file_in_one_line(f32, tmp_path, backend, missing):
    """policy_model.h missing: two worker tracebacks, 120 lines of gcc, a 60 s wait, then "did not
    join ... is every board started and connected?"."""
    bad = _broken(f32, tmp_path, "bad", lambda d: (d / missing).unlink())
    r = _cli("run", "--boards", "10", "--model", str(bad), "--backend", backend, *SMALL)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and missing in lines[0], r.stderr
    assert "did not join" not in r.stderr


def test_a_gcc_failure_is_a_short_input_error(f32, tmp_path):
    from swarmform.spec.errors import InputError
    from swarmform.toolchain.host import PolicyLib

    bad = _broken(f32, tmp_path, "cut", lambda d: (d / "policy_model.c").write_text(
        (d / "policy_model.c").read_text()[:3000]))
    with pytest.raises(InputError) as exc:
        PolicyLib(bad)
    text = str(exc.value)
    assert "policy_model.c" in text and "error" in text and text.count("\n") <= 8


# ---- 3. verify: a broken folder is bad input (exit 2), not a broken bound (exit 1) -------------------
def _old_manifest(d: Path) -> None:
    doc = json.loads((d / "manifest.json").read_text())
    (d / "manifest.json").write_text(json.dumps({**doc, "format_version": 1}))


_BREAKS = {
    "manifest.json": lambda d: (d / "manifest.json").unlink(),
    "policy_model.h": lambda d: (d / "policy_model.h").unlink(),
    "policy_model.c": lambda d: (d / "policy_model.c").unlink(),
    "model.pt": lambda d: (d / "model.pt").unlink(),
    "policy_c.onnx": lambda d: (d / "policy_c.onnx").unlink(),
    "format_version": _old_manifest,
    "not a swarmform model file": lambda d: (d / "model.pt").write_bytes((d / "model.pt").read_bytes()[:500]),
}


@pytest.mark.parametrize("says", list(_BREAKS))
def test_verify_names_what_is_wrong_with_a_broken_folder(f32, tmp_path, capsys, says):
    bad = _broken(f32, tmp_path, "bad", _BREAKS[says])
    rc = main(["verify", str(bad), "--skip-closed-loop", "--parity-episodes", "1"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert says in err and err.count("\n") == 1


# ---- 8. the summary reports what went wrong -----------------------------------------------------------
def test_the_summary_reports_late_and_rejected_messages(f32, tmp_path):
    """--latency 1: 44,252 messages rejected, and the summary said "deadline misses 0" only.  Since
    board.c caches neighbours' messages, a late one is used at the receiver's next tick (age 1), not
    rejected: the summary still says how many came late, and that no board rejected any."""
    record = tmp_path / "log.jsonl"
    r = _cli("run", "--boards", "10", "--model", str(f32), "--latency", "1", "--noise", "0.01",
             "--record", str(record), *SMALL)
    assert r.returncode == 0, r.stderr
    ep = json.loads(record.read_text().splitlines()[-1])["episode_summary"]
    assert ep["late"] > 0 and ep["delivered"] == 0 and ep["lost"] == 0
    assert ep["rejected"] == {} and ep["ignored"] is not None
    line = r.stdout.strip().splitlines()[-1]
    assert f"late {ep['late']}" in line and "rejected by boards 0;" in line
    assert "latency 1" in line and "sensing noise range 0.01 m" in line
    assert "slot handshake correct in 1/1" in line


def test_radio_loss_is_counted_the_same_in_process_and_over_zenoh(f32):
    from swarmform.hil_sim.server import EpisodeServer, RadioConfig
    from swarmform.hil_sim.templates import builtin
    from swarmform.runtime.engine import open_engine
    from swarmform.runtime.local import run_local
    from swarmform.runtime.run import RunSpec, run

    radio = RadioConfig(loss=0.3)
    spec = RunSpec(n=10, templates=[builtin("circular", 10)], model=f32, horizon=10, radio=radio,
                   status=False)
    ep = run(spec).episodes[0]
    engines = [open_engine("native", f32, i, spec.layer_timeout_ms) for i in range(10)]
    _, st = run_local(EpisodeServer(spec.templates[0], 0, 0, 10, radio=radio), engines)
    assert ep["lost"] > 0
    assert {k: ep[k] for k in ("delivered", "late", "lost", "stale")} == \
        {k: st[k] for k in ("delivered", "late", "lost", "stale")}
