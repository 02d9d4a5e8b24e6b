"""The `swarmform` command line: teacher run, its JSON / dump / plot outputs, re-scoring, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from swarmform.cli import main
from swarmform.hil_sim.scoring import METRICS, score_episode
from swarmform.hil_sim.templates import builtin

ROW_KEYS = {"shape", "in_mean", *METRICS}


@pytest.fixture(scope="module")
def teacher_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("teacher")
    paths = {k: out / name for k, name in (("json", "table.json"), ("dump", "finals.jsonl"),
                                           ("plot", "finals.png"))}
    rc = main(["teacher", "--n", "6", "--shape", "triangular", "--seeds", "1", "--episodes", "2",
               "--horizon", "20", "--json", str(paths["json"]), "--dump-final", str(paths["dump"]),
               "--plot", str(paths["plot"])])
    return rc, paths


def test_teacher_returns_zero_and_writes_the_table(teacher_run):
    rc, paths = teacher_run
    assert rc == 0
    doc = json.loads(paths["json"].read_text())
    assert set(doc) == {"n", "rows", "mean"}
    assert doc["n"] == 6
    assert len(doc["rows"]) == 1
    row = doc["rows"][0]
    assert set(row) == ROW_KEYS
    assert row["shape"] == "triangular"
    for m in METRICS:
        assert isinstance(row[m], float)
        assert doc["mean"][m] == pytest.approx(row[m])
    # two episodes: success rates are multiples of 1/2; rates within [0, 1]
    for m in ("succ@0.4d", "succ@0.25d"):
        assert row[m] in (0.0, 0.5, 1.0)
    assert 0.0 <= row["agent_match"] <= 1.0
    assert row["match_d"] > 0.0 and row["coll_per_n"] >= 0.0


def test_teacher_dump_and_plot(teacher_run):
    _, paths = teacher_run
    lines = paths["dump"].read_text().splitlines()
    assert len(lines) == 1
    rec = json.loads(lines[0])
    assert rec["n"] == 6 and rec["shape"] == "triangular"
    eps = np.asarray(rec["episodes"])
    assert eps.shape == (2, 6, 2)
    assert np.all(np.isfinite(eps))
    np.testing.assert_allclose(np.asarray(rec["template"]), builtin("triangular", 6).points, atol=1e-7)
    # the table's match_d is the mean of the dumped finals' scores (to the dump's 7 decimals)
    table = json.loads(paths["json"].read_text())["rows"][0]
    md = np.mean([score_episode(e, builtin("triangular", 6).points).match_d for e in eps])
    assert md == pytest.approx(table["match_d"], abs=1e-4)
    png = paths["plot"].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(png) > 1000


def test_score_rescores_the_dump(teacher_run, tmp_path, capsys):
    _, paths = teacher_run
    out = tmp_path / "rescored.json"
    assert main(["score", str(paths["dump"]), "--json", str(out)]) == 0
    assert "triangular" in capsys.readouterr().out
    again = json.loads(out.read_text())["rows"][0]
    first = json.loads(paths["json"].read_text())["rows"][0]
    assert again["shape"] == "triangular"
    for m in ("succ@0.4d", "succ@0.25d", "agent_match"):
        assert again[m] == first[m]
    assert again["match_d"] == pytest.approx(first["match_d"], abs=1e-4)
    assert again["coll_per_n"] is None  # a dump holds no collisions: null in strict JSON


def test_score_a_dump_without_template_uses_the_builtin(tmp_path, capsys):
    q = builtin("hexagonal", 10).points
    dump = tmp_path / "d.jsonl"
    dump.write_text(json.dumps({"n": 10, "shape": "hexagonal", "episodes": [q.tolist(), (q + 1).tolist()]})
                    + "\n")
    out = tmp_path / "s.json"
    assert main(["score", str(dump), "--json", str(out)]) == 0
    row = json.loads(out.read_text())["rows"][0]
    assert row["match_d"] < 1e-9 and row["succ@0.25d"] == 1.0 and row["agent_match"] == 1.0


def test_bad_shape_file_path_gives_rc_2_and_names_the_file(tmp_path, capsys):
    missing = tmp_path / "no" / "such_shape.json"
    rc = main(["teacher", "--n", "6", "--shape", str(missing), "--seeds", "1", "--episodes", "1",
               "--horizon", "2"])
    assert rc == 2
    err = capsys.readouterr().err
    assert str(missing) in err
    assert "no such shape file" in err
    assert err.startswith("swarmform teacher: error:")


def test_bad_shape_file_content_gives_rc_2(tmp_path, capsys):
    bad = tmp_path / "two_points.json"
    bad.write_text(json.dumps({"points": [[0, 0], [0.1, 0]]}))
    assert main(["teacher", "--n", "6", "--shape", str(bad), "--seeds", "1", "--episodes", "1",
                 "--horizon", "2"]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "at least 3 points" in err


def test_unknown_shape_name_gives_rc_2(capsys):
    assert main(["teacher", "--n", "6", "--shape", "pentagram", "--seeds", "1", "--episodes", "1",
                 "--horizon", "2"]) == 2
    assert "unknown shape 'pentagram'" in capsys.readouterr().err


def test_user_shape_file_runs(tmp_path):
    shape = tmp_path / "kite.json"
    shape.write_text(json.dumps({"name": "kite", "points": [[0, 0], [0.05, 0], [0, 0.05], [0.05, 0.05],
                                                            [0.1, 0.1]]}))
    out = tmp_path / "t.json"
    assert main(["teacher", "--n", "5", "--shape", str(shape), "--seeds", "1", "--episodes", "1",
                 "--horizon", "3", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["rows"][0]["shape"] == "kite"


def test_bad_dump_record_gives_rc_2(tmp_path, capsys):
    dump = tmp_path / "bad.jsonl"
    dump.write_text('{"n": 6, "shape": "triangular", "episodes": [[[0, 0]]]}\n')
    assert main(["score", str(dump)]) == 2
    err = capsys.readouterr().err
    assert f"{dump}:1" in err and "'episodes' must be [episodes][6][2]" in err


def test_missing_subcommand_exits():
    with pytest.raises(SystemExit):
        main([])


def test_missing_dump_file_gives_rc_2(tmp_path, capsys):
    missing = tmp_path / "missing.jsonl"
    assert main(["score", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err


def test_score_table_does_not_invent_a_horizon(teacher_run, capsys):
    _, paths = teacher_run
    assert main(["score", str(paths["dump"])]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert "horizon 300" not in header
