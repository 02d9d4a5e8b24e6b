"""One home per shared constant: spec/limits.py (world, wire, contract sizes), trainer/actor.py's
ATTENTION_SLOPE, hil_sim.sensing.nearest_first (the neighbour-selection rule).  These tests fail
when a side types one of them again instead of importing it."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from swarmform.spec import features, limits
from swarmform.spec import protocol as P
from swarmform.spec.world import DEFAULT

REPO = Path(__file__).resolve().parent.parent
ROOMS = ("hil_sim", "trainer", "export", "runtime", "toolchain", "swarmform")


def _python_files():
    for room in ROOMS:
        yield from sorted((REPO / room).rglob("*.py"))


def _assigned_names(path: Path) -> set[str]:
    """Names a module binds at its top level by assignment (not by import)."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
            node, ast.AnnAssign) else []
        names |= {t.id for t in targets if isinstance(t, ast.Name)}
    return names


def test_every_side_reads_the_same_sizes():
    assert DEFAULT.latent_dim == limits.LATENT_DIM
    sizes = {f.name: f.size for f in (*features.NODE_FEATURES, *features.EDGE_FEATURES)}
    assert sizes["z"] == sizes["z_src"] == limits.LATENT_DIM
    assert (P.TEAM_MAX, P.SENSE_MAX, P.LATENT_DIM) == (limits.TEAM_MAX, limits.SENSE_MAX, limits.LATENT_DIM)
    # no feature is sized by the team (contract v3): a model serves every team the wire carries
    assert all(f.size <= limits.LATENT_DIM for f in (*features.NODE_FEATURES, *features.EDGE_FEATURES))
    # ... and keeps at most what one SENSE lists
    assert features.K_MAX <= limits.SENSE_MAX


def test_no_module_defines_a_shared_size_again():
    """LATENT_DIM, TEAM_MAX and SENSE_MAX are assigned in limits.py only, and no module brings back
    N_MAX, the name that meant both the role slots (32) and the largest team (128)."""
    shared = {"LATENT_DIM", "TEAM_MAX", "SENSE_MAX", "SENSE_MAX_NBR", "N_MAX"}
    for path in _python_files():
        if path.name == "limits.py" and path.parent.name == "hil_sim":
            continue
        again = _assigned_names(path) & shared
        assert not again, f"{path.relative_to(REPO)} defines {sorted(again)}: import spec.limits"


def test_the_attention_slope_is_typed_once():
    """Only trainer/actor.py holds the number; the Python users import it, and the C kernels read
    the macros of the generated nn_consts.h."""
    literal = re.compile(r"leaky_relu\([^)]*,\s*[0-9.]+\)|LeakyRelu.*alpha=[0-9.]|LRELU_SLOPE_Q15 = [0-9]")
    for path in _python_files():
        hits = [line for line in path.read_text().splitlines() if literal.search(line)]
        assert not hits, f"{path.relative_to(REPO)} types the slope: {hits}"
    for path in sorted((REPO / "firmware" / "core" / "nn").glob("*.c")):
        text = path.read_text()
        assert "0.2f" not in text and "6554" not in text, f"{path.name}: use NN_LEAKY_SLOPE_*"


def test_the_neighbour_rule_has_one_home():
    """The stable sort that is the rule lives in hil_sim/sensing.py; the sites call nearest_first."""
    sites = ("hil_sim/server.py", "trainer/contract.py", "tests/board_reference.py", "export/rollout.py")
    for site in sites:
        text = (REPO / site).read_text()
        assert "argsort" not in text and "nearest_first(" in text, site
