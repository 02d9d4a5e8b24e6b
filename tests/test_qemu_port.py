"""firmware/ports/qemu: the board core as a bare-metal Cortex-M3 image (soft float) under
qemu-system-arm -M mps2-an385, speaking the protocol over the emulated CMSDK UART0 on QEMU's
stdio.  It sends HELLO with the model's hash and runs ticks of a 3-robot exchange against two
host-port boards (the test wires the messages between them).  f32: its action equals the exported
policy run on the host to 1e-4 (newlib's libm and soft float against glibc); int8: it equals the
host port's action bit for bit."""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest
from port_link import (
    assert_bad_frames_answered,
    host_board,
    host_reference,
    one_tick,
    process_link,
    reference_actions,
    scene,
    stop_processes,
)
from tools import HANG_GUARD_S

from swarmform.spec import features

pytestmark = pytest.mark.toolchain


@pytest.fixture(scope="module", params=["f32", "int8"])
def built(request, n10_export):
    from tools import require

    require("gcc")
    qemu = require("qemu-system-arm")
    cc = require("arm-none-eabi-gcc")
    from swarmform.toolchain.host import PolicyLib, build_host_port, build_qemu_port

    d = n10_export(request.param)
    return request.param, qemu, build_qemu_port(d, cc), build_host_port(d), PolicyLib(d)


def _qemu(qemu, image):
    # the UART on a plain stdio chardev (no monitor mux: 0x01 is data, not an escape)
    return subprocess.Popen([qemu, "-M", "mps2-an385", "-nodefaults", "-display", "none",
                             "-chardev", "stdio,id=uart0,signal=off", "-serial", "chardev:uart0",
                             "-kernel", str(image)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)





def test_image_fits_the_an385(built):
    from tools import require

    scheme, _, image, _, _ = built
    size = require("arm-none-eabi-size")
    text, data, bss = map(int, subprocess.run([size, str(image)], capture_output=True, text=True,
                                              check=True).stdout.splitlines()[1].split()[:3])
    print(f"{scheme} image: text {text}, data {data}, bss {bss}")
    assert text + data < 4 << 20 and data + bss < 64 << 10


def test_emulated_board_runs_ticks_like_the_host(built):
    scheme, qemu, image, host, policy = built
    scenes = [scene(seed) for seed in range(3)]  # a fresh EPISODE each time: three scenes in one boot
    if scheme == "f32":
        want = [reference_actions(policy, robots) for robots in scenes]
    else:
        want = host_reference(host, scenes)
    procs = [_qemu(qemu, image)]
    try:
        procs += [host_board(host, i) for i in (1, 2)]
        links = [process_link(p) for p in procs]
        name, v = links[0].frame(timeout=HANG_GUARD_S)
        assert name == "HELLO" and v["board_id"] == 0x00E3
        assert bytes(v["model_hash"]).hex() == policy.model_hash[:16]
        assert v["contract_version"] == features.CONTRACT_VERSION
        assert all(link.frame()[0] == "HELLO" for link in links[1:])
        for t, robots in enumerate(scenes):
            start = time.monotonic()
            got = one_tick(links, robots, tick=t + 1, timeout=HANG_GUARD_S)
            diff = np.abs(got[0] - want[t][0]).max()
            print(f"{scheme} tick {t + 1} through the emulated board: {time.monotonic() - start:.3f} s, "
                  f"action {got[0]}, max |diff| to the host {diff:.1e}")
            if scheme == "f32":
                np.testing.assert_allclose(got[0], want[t][0], rtol=1e-4, atol=1e-4)
                np.testing.assert_allclose(got[1:], want[t][1:], rtol=1e-5, atol=1e-5)
            else:
                np.testing.assert_array_equal(got, want[t])
            assert np.abs(got[0]).max() > 1e-3
        assert_bad_frames_answered(links[0])  # corrupt input: ERROR frames, and it goes on
        assert procs[0].poll() is None
    finally:
        stop_processes(procs)
