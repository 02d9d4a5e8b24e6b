"""The esp32 port's app against the real ESP-IDF headers (toolchain/esp32_check.py): every menuconfig
variant compiles clean for the ESP32-C3 (the link, ESP-NOW on or off, each radio channel preset),
and a mistake in it does not."""

from __future__ import annotations

import pytest

from swarmform.toolchain import esp32_check


def _headers_or_skip():
    from tools import require, require_dep

    require(esp32_check.CC)
    return require_dep(esp32_check.find_idf_headers, "ESP-IDF headers")


@pytest.mark.toolchain
@pytest.mark.parametrize("name", list(esp32_check.VARIANTS))
def test_the_app_compiles_against_the_idf_headers(n10_export, name):
    _headers_or_skip()
    res = esp32_check.check(n10_export("int8"), esp32_check.VARIANTS[name])
    assert res.returncode == 0, res.stderr[-3000:]


@pytest.mark.toolchain
def test_a_mistake_in_the_app_fails_the_check(n10_export, tmp_path):
    _headers_or_skip()
    src = (esp32_check.PORTS / "esp32" / "main" / "main.c").read_text()
    bad = tmp_path / "main.c"
    bad.write_text(src.replace("rate.rate = CHANNEL_PHY_RATE;", "rate.rate = CHANNEL_PHY_RATE + wrong;"))
    res = esp32_check.check(n10_export("int8"), esp32_check.VARIANTS["uart0 espnow-6m"], bad)
    assert res.returncode != 0 and "wrong" in res.stderr
