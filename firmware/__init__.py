"""The firmware sources (C), shipped inside the Python package so that an installed swarmform can
build boards: `ROOT` is this folder in a checkout and in an installed wheel alike."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent
CORE = ROOT / "core"
PORTS = ROOT / "ports"
