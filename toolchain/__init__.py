"""The toolchain room: what turns firmware sources and an export folder into running code.

  host.py            the host builds of the policy and the ports (cached by spec/build_cache.py);
                     ctypes bindings to the policy (PolicyLib)
  board_lib.py       the C board core (board.c) through ctypes, the one board state machine that
                     every runtime backend runs; its policy stages native C or supplied by Python
  firmware_build.py  `swarmform firmware build`: a port or the core library for a board target
  targets.py         the board targets: memory, FPU, cross compiler, flags
  manifest.py        an export folder's manifest.json: its one writer and one reader
  flash.py           `swarmform flash`: image checks, esptool, UF2 drives, picotool

It depends on the firmware sources and hil_sim's error types only; export/ and runtime/ import it.
"""
