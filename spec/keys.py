"""The Zenoh key expressions of a run, defined once (documented in runtime/README.md).

Every key starts with `swarmform/<run>/`, so several runs can share one router.  `<i>` is the
board's robot index 0..N-1: its name on Zenoh and its robot id inside frames (the EPISODE's id; the
slot it holds is the handshake's and the trades', carried in its messages).  `<gateway>` names a
Zenoh session that serves boards (its zid): a tick's frames travel per gateway, batched
(runtime/gateway_batch.py), the slot handshake's HANDSHAKE chunks among them.  `ctl` and `status`
are JSON.
"""

from __future__ import annotations

ROOT = "swarmform"


class Keys:
    def __init__(self, run: str = "default"):
        if not run or any(c in run for c in "/*$?#"):
            raise ValueError(f"run name {run!r}: use letters, digits, '-' or '_'")
        self.base = f"{ROOT}/{run}"

    # world -> board i (rare: episode control)
    def ctl(self, i: int) -> str:  # JSON: episode start / end / stop
        return f"{self.base}/world/{i}/ctl"

    # board i -> world
    def status(self, i: int) -> str:  # JSON: ready (with HELLO fields and the board's gateway), counts
        return f"{self.base}/board/{i}/status"

    def alive(self, i: int) -> str:  # liveliness token
        return f"{self.base}/board/{i}/alive"

    # every tick's frames, one key each way per gateway (a Zenoh session serving boards; gateway_batch.py)
    def down(self, gateway: str) -> str:  # world -> gateway: SENSE, the radio's deliveries, lockstep closes
        return f"{self.base}/gateway/{gateway}/down"

    def up(self, gateway: str) -> str:  # gateway -> world: NEIGHBOUR_MSG broadcasts, ACTION, ERROR
        return f"{self.base}/gateway/{gateway}/up"

    # the world's wildcards
    @property
    def all_up(self) -> str:
        return f"{self.base}/gateway/*/up"

    @property
    def all_status(self) -> str:
        return f"{self.base}/board/*/status"

    @property
    def all_alive(self) -> str:
        return f"{self.base}/board/*/alive"

    def index_of(self, key) -> int:
        """The <i> of a concrete per-board key."""
        return int(str(key).split("/")[3])

    @staticmethod
    def gateway_of(key) -> str:
        """The <gateway> of a concrete gateway key."""
        return str(key).split("/")[3]
