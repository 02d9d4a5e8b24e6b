"""The motor mixer (firmware/core/mixer.c): (u, w) -> differential-drive wheel commands that
reproduce the world's body motion, saturation that keeps the turn, and bad geometry named."""

from __future__ import annotations

import ctypes
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmform.spec.world import DEFAULT


class Geometry(ctypes.Structure):
    _fields_ = [(n, ctypes.c_float) for n in
                ("wheel_base", "wheel_radius", "v_max", "yaw_rate_max", "wheel_omega_max")]


# A small robot: 8 cm track, 2 cm wheels, the world's limits, a motor with room for a full turn.
ROBOT = dict(wheel_base=0.08, wheel_radius=0.02, v_max=DEFAULT.v_max,
             yaw_rate_max=DEFAULT.dtheta_max / DEFAULT.dt, wheel_omega_max=60.0)


@pytest.fixture(scope="module")
def lib():
    from tools import require

    require("gcc")
    from swarmform.toolchain.host import CORE, compile_shared

    lib = ctypes.CDLL(str(compile_shared([CORE / "mixer.c"], [CORE], "mixer")))
    lib.mixer_mix.argtypes = [ctypes.POINTER(Geometry), ctypes.c_float, ctypes.c_float,
                              ctypes.POINTER(ctypes.c_float)]
    lib.mixer_unmix.argtypes = [ctypes.POINTER(Geometry), ctypes.POINTER(ctypes.c_float),
                                ctypes.POINTER(ctypes.c_float), ctypes.POINTER(ctypes.c_float)]
    return lib


def mix(lib, g: dict, u: float, w: float):
    wheels = (ctypes.c_float * 2)()
    sat = lib.mixer_mix(ctypes.byref(Geometry(**g)), u, w, wheels)
    return wheels[0], wheels[1], sat


def unmix(lib, g: dict, left: float, right: float):
    v, r = ctypes.c_float(), ctypes.c_float()
    lib.mixer_unmix(ctypes.byref(Geometry(**g)), (ctypes.c_float * 2)(left, right), ctypes.byref(v),
                    ctypes.byref(r))
    return v.value, r.value


@settings(max_examples=300, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1))
def test_wheels_give_the_worlds_body_motion(lib, u, w):
    """Unsaturated, the wheels drive exactly v = u v_max and yaw rate w dtheta_max / dt."""
    left, right, sat = mix(lib, ROBOT, u, w)
    v, r = unmix(lib, ROBOT, left, right)
    rim = ROBOT["wheel_radius"] * ROBOT["wheel_omega_max"]
    assert sat == 0 and abs(left) <= 1 and abs(right) <= 1
    assert left == pytest.approx((u * DEFAULT.v_max - 0.5 * w * ROBOT["yaw_rate_max"] * 0.08) / rim, abs=1e-6)
    assert v == pytest.approx(u * DEFAULT.v_max, abs=1e-6)
    assert r == pytest.approx(w * ROBOT["yaw_rate_max"], rel=1e-5, abs=1e-5)


@settings(max_examples=300, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1))
def test_saturation_keeps_the_turn(lib, u, w):
    """A weak motor: wheels stay in [-1, 1], and the ratio of yaw rate to speed (the curvature)
    is the one asked for."""
    weak = {**ROBOT, "wheel_omega_max": 4.0}
    left, right, sat = mix(lib, weak, u, w)
    assert abs(left) <= 1 and abs(right) <= 1
    want_l, want_r, _ = mix(lib, {**weak, "wheel_omega_max": 1e6}, u, w)
    if sat:
        assert max(abs(left), abs(right)) == pytest.approx(1.0, abs=1e-6)
        assert left * want_r == pytest.approx(right * want_l, abs=1e-9)  # same direction of (l, r)
    else:
        assert (left, right) == pytest.approx((want_l * 1e6 / 4.0, want_r * 1e6 / 4.0), rel=1e-5, abs=1e-7)


def test_special_commands(lib):
    left, right, _ = mix(lib, ROBOT, 1.0, 0.0)
    assert left == right > 0
    left, right, _ = mix(lib, ROBOT, 0.0, 1.0)  # turn left on the spot: right wheel forward
    assert left == -right and right > 0
    assert mix(lib, ROBOT, math.nan, 0.3)[:2] == mix(lib, ROBOT, 0.0, 0.3)[:2]
    assert mix(lib, ROBOT, 5.0, -9.0)[:2] == mix(lib, ROBOT, 1.0, -1.0)[:2]


def test_bad_geometry_is_named(lib):
    for i, name in enumerate(ROBOT, start=1):
        for bad in (0.0, -1.0, math.inf, math.nan):
            assert lib.mixer_check(ctypes.byref(Geometry(**{**ROBOT, name: bad}))) == i, (name, bad)
    assert lib.mixer_check(ctypes.byref(Geometry(**ROBOT))) == 0


# ---- ports/common/drive.c: the wheel wiring the pico and esp32 ports share -------------------------
class DriveWheel(ctypes.Structure):
    _fields_ = [("forward", ctypes.c_int), ("duty", ctypes.c_float)]


class Drive(ctypes.Structure):
    _fields_ = [("geometry", Geometry), ("invert", ctypes.c_int * 2)]


@pytest.fixture(scope="module")
def drive_lib(n10_export):
    from tools import require

    require("gcc")
    from swarmform.firmware import PORTS
    from swarmform.toolchain.host import CORE, compile_shared

    src = [CORE / "mixer.c", PORTS / "common" / "drive.c"]
    lib = ctypes.CDLL(str(compile_shared(src, [CORE, PORTS / "common", n10_export("int8")], "drive")))
    lib.drive_init.argtypes = [ctypes.POINTER(Drive), ctypes.c_float, ctypes.c_float, ctypes.c_float,
                               ctypes.c_int, ctypes.c_int]
    lib.drive_command.argtypes = [ctypes.POINTER(Drive), ctypes.c_float, ctypes.c_float,
                                  ctypes.POINTER(DriveWheel)]
    return lib


def test_drive_takes_the_worlds_limits_and_the_robots_wiring(lib, drive_lib):
    d = Drive()
    assert drive_lib.drive_init(ctypes.byref(d), 0.08, 0.02, 60.0, 0, 1) == 0
    g = {n: getattr(d.geometry, n) for n, _ in Geometry._fields_}
    assert g == pytest.approx(ROBOT, rel=1e-6)  # v_max and yaw rate from policy_contract.h
    for u, w in ((0.7, 0.0), (0.3, -0.9), (-1.0, 0.4), (0.0, 0.0)):
        wheels = (DriveWheel * 2)()
        drive_lib.drive_command(ctypes.byref(d), u, w, wheels)
        left, right, _ = mix(lib, ROBOT, u, w)
        for cmd, invert, got in ((left, 0, wheels[0]), (right, 1, wheels[1])):
            assert got.duty == pytest.approx(abs(cmd), abs=1e-7)
            assert got.forward == int((cmd >= 0) != bool(invert))
    wheels = (DriveWheel * 2)()
    drive_lib.drive_command(ctypes.byref(d), math.nan, math.nan, wheels)
    assert wheels[0].duty == wheels[1].duty == 0.0  # NaN counts as 0: stopped


def test_drive_refuses_a_bad_geometry(drive_lib):
    d = Drive()
    assert drive_lib.drive_init(ctypes.byref(d), 0.0, 0.02, 60.0, 0, 1) == 1  # MIXER_BAD_WHEEL_BASE
    assert drive_lib.drive_init(ctypes.byref(d), 0.08, 0.02, math.inf, 0, 1) == 5
