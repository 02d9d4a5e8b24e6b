"""The ground floor: every definition two rooms share, defined once, torch-free and Zenoh-free.

    limits.py        sizes the world, the wire and the firmware share (latent size, team and sense limits)
    errors.py        InputError, the one error type for bad user input (CLI exit status 2)
    world.py         the world constants of docs/BENCHMARK.md (WorldConfig, sensor noise, horizons)
    features.py      the observation contract's table (node and edge features, K_MAX, A_MAX, HIDDEN)
    protocol.py      the board wire protocol's frame table and its codec (firmware/PROTOCOL.md)
    link_timing.py   how long a layer of messages takes on each board link, and the layer timeouts
    keys.py          the Zenoh key expressions of a run
    flags.py         command-line options from a dataclass (each room's options, one field one flag)
    build_cache.py   where compiled C is cached, and the one hash-keyed compile (world kernels, boards)

Every room may import spec; spec imports no room (tests/test_rooms.py).  The C side reads these
through generated headers (`python -m swarmform.generated`).
"""
