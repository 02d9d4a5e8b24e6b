"""Shared fixtures: the shipped n10 model exported once per session and scheme (the firmware
core tests compile against its generated policy_model.h)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def one_torch_thread():
    """Tiny tensors: torch's thread pool only adds overhead, and more so on busy cores.  Modules
    that run many small torch ops use it: pytestmark = pytest.mark.usefixtures("one_torch_thread")."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def n10_export(tmp_path_factory):
    """scheme -> folder holding `swarmform export` of the reference n10 weights (made on first use).

    tests/data/n10_reference.pt is models/n10.pt as it was before the switching fine-tune (weights
    sha256 de09fc87...).  The tests that hold the C boards, the runtime and the batched world to
    each other compare whole trajectories in float32, and contacts amplify float differences in a
    way that depends on the weights, so their bounds were measured on these; the shipped file's own
    C-vs-torch figures are its verify reports (models/n10.verify-*.txt)."""
    made: dict[str, Path] = {}

    def get(scheme: str) -> Path:
        if scheme not in made:
            from swarmform.export.commands import export

            out = tmp_path_factory.mktemp(f"n10_{scheme}") / scheme
            target = "rp2040" if scheme == "int8" else "host"
            export(REPO / "tests" / "data" / "n10_reference.pt", scheme, out, target, 1, False)
            made[scheme] = out
        return made[scheme]

    return get

# Property tests run a fixed, reproducible set of examples: a CI run must not pass or fail by the
# luck of the draw (see test_physics.py on torch's sqrt rounding).  Explore more locally with
# `pytest --hypothesis-seed=N` or a larger max_examples.
from hypothesis import settings as _hyp_settings  # noqa: E402

# deadline=None: no example may fail because the machine is slow (hypothesis's default is 200 ms).
_hyp_settings.register_profile("swarmform", derandomize=True, deadline=None)
_hyp_settings.load_profile("swarmform")
