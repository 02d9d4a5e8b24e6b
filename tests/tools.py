"""Toolchain gate for tests that need a compiler or an emulator.

    from tools import require
    CC = require("gcc")          # at module level or in a fixture

Where the tool is missing the test is skipped, unless SWARMFORM_REQUIRE_TOOLCHAINS=1 is set
(CI on a machine that must have it): then it fails, so a missing install cannot pass as green.
"""

from __future__ import annotations

import os
import shutil

import pytest

ENV = "SWARMFORM_REQUIRE_TOOLCHAINS"


def required() -> bool:
    return os.environ.get(ENV, "") == "1"


def require(tool: str) -> str:
    """Path of `tool`, or skip (fail when SWARMFORM_REQUIRE_TOOLCHAINS=1) if it is not on PATH."""
    path = shutil.which(tool)
    if path is None:
        msg = f"{tool} not found on PATH"
        if required():
            pytest.fail(f"{msg} and {ENV}=1", pytrace=False)
        pytest.skip(msg)
    return path


# A wall-clock limit in a test is a hang guard only, never a speed check: a loaded machine (two cores
# shared with other work) runs 5-20x slower than an idle one, and no test may fail for that.  Every
# subprocess/join/read timeout in tests/ is this, or a literal >= 300 s (test_first_hour_cli.py
# holds tests/ to that); speed is measured by bench/, not asserted by tests.
HANG_GUARD_S = 600.0


DEPS_ENV = "SWARMFORM_DEPS"


def require_dep(find, what: str):
    """find() of something no registry offers (the Pico SDK, the RP2040 boot ROM), or skip where
    it is not on this machine.  A machine that names its deps folder ($SWARMFORM_DEPS, which
    .ci/run sets when one exists) promises them: there, with SWARMFORM_REQUIRE_TOOLCHAINS=1, a
    missing one fails."""
    from swarmform.spec.errors import InputError

    try:
        return find()
    except InputError as exc:
        msg = f"no {what} here ({exc})"
        if required() and os.environ.get(DEPS_ENV):
            pytest.fail(f"{msg}, though {DEPS_ENV}={os.environ[DEPS_ENV]} and {ENV}=1", pytrace=False)
        pytest.skip(msg)
