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
