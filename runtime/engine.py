"""One board's control tick behind a frame interface: wire frames in, wire frames out.

Every backend behaves like a board on a serial line (firmware/core/board.c, firmware/PROTOCOL.md):
`feed` takes one frame's COBS bytes (EPISODE, SENSE, NEIGHBOUR_MSG) and returns the frames the
board sends (NEIGHBOUR_MSG layer 0/1, ACTION, ERROR); `poll` lets a layer past its deadline go on
without the missing neighbours.

  native  the firmware core's host build (firmware/ports/host/board_lib.c) through ctypes
  onnx    `PyEngine` (board.c's state machine in Python) over the export's three ONNX graphs
  torch   `PyEngine` over the checkpoint's actor.stage_a/b/c

The native path imports neither torch nor trainer/.  The onnx and torch backends build their
features with trainer.contract (the one definition of the observation contract), imported lazily.
"""

from __future__ import annotations

import ctypes
import json
import struct
from pathlib import Path

import numpy as np

from swarmform.hil_sim.errors import InputError
from swarmform.runtime import protocol as P

FW_VERSION = 0x000100  # board.h BOARD_FW_VERSION
NO_FIELD = 0xFFFF
E = P.ERROR_CODE
T = {f.name: f.code for f in P.FRAMES}
BACKENDS = ("native", "onnx", "torch")


class EngineInputError(InputError):
    """A model folder or checkpoint an engine cannot run; names the file and field."""


def field_index(frame: str, name: str) -> int:
    """The PROTO_<FRAME>_<FIELD>_F index: fixed fields in table order, then record fields."""
    fr = P.BY_NAME[frame]
    names = [f.name for f in fr.fields] + [f"{fr.record_name}.{f.name}" for f in fr.record]
    return names.index(name)


F_EPISODE_TEAM_SIZE = field_index("EPISODE", "team_size")
F_EPISODE_SLOT = field_index("EPISODE", "slot")
F_SENSE_TICK = field_index("SENSE", "tick")
F_MSG_TICK = field_index("NEIGHBOUR_MSG", "tick")
F_MSG_LAYER = field_index("NEIGHBOUR_MSG", "layer")
F_MSG_PAYLOAD = field_index("NEIGHBOUR_MSG", "payload.byte")
F_ERROR_CODE = field_index("ERROR", "code")
_COUNT_FIELD = {f.code: (field_index(f.name, f.count_field) if f.count_field else NO_FIELD)
                for f in P.FRAMES}
_COUNT_OFF = {f.code: sum(x.size for x in f.fields[:[x.name for x in f.fields].index(f.count_field)])
              for f in P.FRAMES if f.count_field}

# type -> (fixed part, record size, largest payload, count offset or -1, max count, count field)
_LAYOUT = {f.code: (f.fixed_len, f.record_len, f.max_len, _COUNT_OFF.get(f.code, -1), f.max_count,
                    _COUNT_FIELD[f.code]) for f in P.FRAMES}
_T_EPISODE, _T_MSG, _T_ERROR = T["EPISODE"], T["NEIGHBOUR_MSG"], T["ERROR"]
_MSG_LAYER_OFF = 4  # tick u32, then layer
assert P.BY_NAME["NEIGHBOUR_MSG"].fields[1].name == "layer" and P.BY_NAME["NEIGHBOUR_MSG"].fields[0].size == 4


split_frames = P.split_frames


# ---- a fast codec with board.c's rejection reasons (code, about, field) ---------------------------
class _Reject(Exception):
    def __init__(self, code: int, about: int, field: int):
        self.code, self.about, self.field = code, about, field


def _cobs_decode(data: bytes) -> bytes | None:
    """cobs.c's decode (protocol.cobs_decode, the same checks), or None where it fails."""
    try:
        return P.cobs_decode(data)
    except P.ProtocolError:
        return None


_cobs_encode = P.cobs_encode


def _frame(type_code: int, payload: bytes) -> bytes:
    body = bytes((P.VERSION, type_code)) + payload
    body += struct.pack("<H", P.crc16_ccitt_false(body))
    return P.cobs_encode(body) + b"\x00"


def _decode(wire: bytes) -> tuple[int, bytes]:
    """(type, payload) of a valid frame, or _Reject in the order protocol.c checks."""
    if wire[-1:] == b"\x00":
        wire = wire[:-1]
    if len(wire) > P.WIRE_MAX:
        raise _Reject(E["OVERSIZE"], 0, NO_FIELD)
    body = _cobs_decode(wire)
    if body is None:
        raise _Reject(E["COBS"], 0, NO_FIELD)
    n = len(body)
    if n > P.BODY_MAX:
        raise _Reject(E["OVERSIZE"], 0, NO_FIELD)
    if n < P.HEADER_LEN + P.CRC_LEN:
        raise _Reject(E["SHORT"], 0, NO_FIELD)
    typ = body[1]
    if body[-2] | body[-1] << 8 != P.crc16_ccitt_false(body[:-2]):
        raise _Reject(E["CRC"], typ, NO_FIELD)
    if body[0] != P.VERSION:
        raise _Reject(E["VERSION"], typ, NO_FIELD)
    lay = _LAYOUT.get(typ)
    if lay is None:
        raise _Reject(E["TYPE"], typ, NO_FIELD)
    fixed, rec, max_len, count_off, max_count, count_field = lay
    p = body[P.HEADER_LEN:-P.CRC_LEN]
    if len(p) > max_len:
        raise _Reject(E["OVERSIZE"], typ, NO_FIELD)
    if len(p) < fixed:
        raise _Reject(E["SHORT"], typ, NO_FIELD)
    count = p[count_off] if count_off >= 0 else 0
    if count > max_count:
        raise _Reject(E["RANGE"], typ, count_field)
    if len(p) != fixed + rec * count:
        raise _Reject(E["LENGTH"], typ, count_field)
    if typ == _T_EPISODE:
        if not 1 <= p[0] <= max_count:
            raise _Reject(E["RANGE"], typ, F_EPISODE_TEAM_SIZE)
        if p[1] >= p[0]:
            raise _Reject(E["RANGE"], typ, F_EPISODE_SLOT)
    elif typ == _T_MSG and p[_MSG_LAYER_OFF] > 1:
        raise _Reject(E["RANGE"], typ, F_MSG_LAYER)
    elif typ == _T_ERROR and p[0] >= len(P.ERRORS):
        raise _Reject(E["RANGE"], typ, F_ERROR_CODE)
    return typ, p


_NBR = P.record_dtype("SENSE")
_MSG_FIXED, _ERROR_FIXED = P.fixed_struct("NEIGHBOUR_MSG"), P.fixed_struct("ERROR")
_MSG_PAYLOAD_HEAD = P.fields_struct(P.MSG_HEAD)  # encoding, frac, count
_MSG0_V_OFF = P.MSG0_EXTRA[0].size  # z, then v_body, then slot after the vector
_MSG0_SLOT_OFF = _MSG0_V_OFF + P.MSG0_EXTRA[1].size
_EPISODE_FIXED, _SENSE_FIXED = P.BY_NAME["EPISODE"].fixed_len, P.BY_NAME["SENSE"].fixed_len
_SENSE_COUNT = _COUNT_OFF[T["SENSE"]]


# ---- the interface ---------------------------------------------------------------------------
class Engine:
    """One board: wire frames in, wire frames out (board.c's semantics)."""

    backend: str = ""
    errors: int = 0  # ERROR frames sent
    ignored: int = 0  # messages from robots not kept this tick, or repeated

    def hello(self) -> bytes:
        """The HELLO wire frame (board id, fw version, contract version, model hash)."""
        raise NotImplementedError

    def feed(self, wire: bytes, now_ms: int) -> list[bytes]:
        """One received frame -> the frames the board sends."""
        raise NotImplementedError

    def poll(self, now_ms: int) -> list[bytes]:
        """Past a layer deadline: go on without the missing neighbours."""
        raise NotImplementedError


def _manifest(export_dir: Path) -> dict:
    path = Path(export_dir) / "manifest.json"
    if not path.is_file():
        raise EngineInputError(f"{path}: no such file (is {export_dir} a `swarmform export` folder?)")
    try:
        man = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise EngineInputError(f"{path}: not JSON ({exc})") from None
    if not isinstance(man, dict):
        raise EngineInputError(f"{path}: not a JSON object")
    for key, sub in (("model", "hash"), ("dims", "hidden"), ("dims", "k_max")):
        if not isinstance(man.get(key), dict) or sub not in man[key]:
            raise EngineInputError(f"{path}: field '{key}.{sub}' missing")
    return man


def _hello(board_id: int, contract_version: int, model_hash: str) -> bytes:
    try:
        h = bytes.fromhex(model_hash[:2 * P.MODEL_HASH_BYTES])
    except (TypeError, ValueError):
        raise EngineInputError(f"model hash {model_hash!r} is not hex") from None
    return _frame(T["HELLO"], struct.pack("<IIH", board_id, FW_VERSION, contract_version) + h)


# ---- native: the C board core through ctypes ---------------------------------------------------
_LIBS: dict[Path, ctypes.CDLL] = {}


def _board_lib(export_dir: Path) -> ctypes.CDLL:
    from swarmform.toolchain.host import CORE, PORTS, board_sources, compile_shared

    src = [*board_sources(export_dir), PORTS / "host" / "board_lib.c"]
    for s in src:
        if not s.is_file():
            raise EngineInputError(f"{s}: no such file (native needs an export's policy_model.c)")
    path = compile_shared(src, [CORE, PORTS / "common", export_dir], "board_engine")
    if path not in _LIBS:
        lib = ctypes.CDLL(str(path))
        vp, sz, u32, u8p = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint32, ctypes.c_char_p
        sig = {"board_lib_sizeof": (sz, []), "board_lib_out_max": (sz, []),
               "board_lib_init": (None, [vp, u32, u32]), "board_lib_hello": (sz, [vp, vp, sz]),
               "board_lib_on_frame": (sz, [vp, u8p, sz, u32, vp, sz]),
               "board_lib_poll": (sz, [vp, u32, vp, sz]), "board_lib_errors": (u32, [vp]),
               "board_lib_ignored": (u32, [vp]), "board_lib_phase": (ctypes.c_int, [vp])}
        for name, (res, args) in sig.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = res, args
        _LIBS[path] = lib
    return _LIBS[path]


class NativeEngine(Engine):
    """The firmware core (board.c + the export's policy_model.c) built for the host."""

    backend = "native"

    def __init__(self, export_dir: Path, board_id: int, layer_timeout_ms: int):
        export_dir = Path(export_dir)
        _manifest(export_dir)
        self.lib = lib = _board_lib(export_dir)
        self._b = ctypes.create_string_buffer(lib.board_lib_sizeof())
        self._p = ctypes.addressof(self._b)
        self._cap = lib.board_lib_out_max()
        self._out = ctypes.create_string_buffer(self._cap)
        self._o = ctypes.addressof(self._out)
        lib.board_lib_init(self._p, board_id & 0xFFFFFFFF, layer_timeout_ms & 0xFFFFFFFF)

    @property
    def errors(self) -> int:
        return self.lib.board_lib_errors(self._p)

    @property
    def ignored(self) -> int:
        return self.lib.board_lib_ignored(self._p)

    @property
    def phase(self) -> int:
        return self.lib.board_lib_phase(self._p)

    def hello(self) -> bytes:
        n = self.lib.board_lib_hello(self._p, self._o, self._cap)
        return self._out.raw[:n]

    def feed(self, wire: bytes, now_ms: int) -> list[bytes]:
        n = self.lib.board_lib_on_frame(self._p, bytes(wire), len(wire), now_ms & 0xFFFFFFFF, self._o,
                                        self._cap)
        return split_frames(ctypes.string_at(self._o, n)) if n else []

    def poll(self, now_ms: int) -> list[bytes]:
        n = self.lib.board_lib_poll(self._p, now_ms & 0xFFFFFFFF, self._o, self._cap)
        return split_frames(ctypes.string_at(self._o, n)) if n else []


# ---- the stages for PyEngine -------------------------------------------------------------------
class OnnxStages:
    """The export's policy_a/b/c.onnx in onnxruntime, one thread, float32; tanh'd action."""

    backend = "onnx"

    def __init__(self, export_dir: Path):
        export_dir = Path(export_dir)
        man = _manifest(export_dir)
        import onnxruntime as ort

        files = (man.get("onnx") or {}).get("stages") or {s: f"policy_{s}.onnx" for s in "abc"}
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.log_severity_level = 3
        self.sess = {}
        for s in "abc":
            path = export_dir / files.get(s, f"policy_{s}.onnx")
            if not path.is_file():
                raise EngineInputError(f"{path}: no such file (manifest field 'onnx.stages.{s}')")
            try:
                self.sess[s] = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
            except Exception as exc:  # onnxruntime raises its own kinds for a broken graph
                raise EngineInputError(f"{path}: not a loadable ONNX graph ({exc})") from None
        self.hidden, self.k_max = int(man["dims"]["hidden"]), int(man["dims"]["k_max"])
        self.n_max = int(man["dims"].get("n_max", P.N_MAX))
        self.model_hash = str(man["model"]["hash"])
        self.contract_version = int(man["model"].get("contract_version", 1))
        self._a, self._b, self._c = (self.sess[s].run for s in "abc")

    def stage_a(self, node):
        return self._a(["m0"], {"node": node})[0]

    def stage_b(self, m0_own, m0_nbr, edge, mask):
        return self._b(["m1"], {"m0_own": m0_own, "m0_nbr": m0_nbr, "edge": edge, "mask": mask})[0]

    def stage_c(self, m1_own, m1_nbr, edge, mask, h):
        a, h2 = self._c(["action", "h_out"], {"m1_own": m1_own, "m1_nbr": m1_nbr, "edge": edge,
                                             "mask": mask, "h": h})
        return a, h2


def _checkpoint_of(model: Path) -> Path:
    """A checkpoint .pt as given, or the one an export folder's manifest names."""
    model = Path(model)
    if not model.is_dir():
        return model
    man = _manifest(model)
    name = man["model"].get("file")
    if not isinstance(name, str) or not (model / name).is_file():
        raise EngineInputError(f"{model / 'manifest.json'}: field 'model.file' ({name!r}) names no file "
                               f"in {model}")
    return model / name


class TorchStages:
    """trainer.checkpoint.load_model -> actor.stage_a/b/c in float32, no grad; tanh'd action."""

    backend = "torch"

    def __init__(self, checkpoint: Path):
        import torch

        from swarmform.trainer.checkpoint import load_model
        from swarmform.trainer.contract import CONTRACT_VERSION, K_MAX, N_MAX

        self.torch = torch
        actor, meta = load_model(_checkpoint_of(checkpoint))
        self.actor = actor.float().eval()
        self.hidden, self.k_max, self.n_max = actor.hidden, K_MAX, N_MAX
        self.model_hash = str(meta.get("hash", ""))
        self.contract_version = int(meta.get("contract_version", CONTRACT_VERSION))

    def stage_a(self, node):
        with self.torch.no_grad():
            return self.actor.stage_a(self.torch.from_numpy(node)).numpy()

    def stage_b(self, m0_own, m0_nbr, edge, mask):
        t = self.torch.from_numpy
        with self.torch.no_grad():
            return self.actor.stage_b(t(m0_own), t(m0_nbr), t(edge), t(mask)).numpy()

    def stage_c(self, m1_own, m1_nbr, edge, mask, h):
        t = self.torch.from_numpy
        with self.torch.no_grad():
            mu, h2 = self.actor.stage_c(t(m1_own), t(m1_nbr), t(edge), t(mask), t(h))
            return self.torch.tanh(mu).numpy(), h2.numpy()


# ---- PyEngine: board.c's state machine in Python ----------------------------------------------
NO_EPISODE, WAIT_SENSE, WAIT_M0, WAIT_M1 = range(4)  # board_phase_t


class PyEngine(Engine):
    """board.c's control tick over Python stages (OnnxStages or TorchStages); f32 messages."""

    def __init__(self, stages, board_id: int, layer_timeout_ms: int):
        import torch

        from swarmform.trainer import contract

        self.torch, self.contract = torch, contract
        self.stages, self.backend = stages, stages.backend
        self.board_id, self.timeout = board_id & 0xFFFFFFFF, layer_timeout_ms & 0xFFFFFFFF
        self.errors = self.ignored = 0
        self.phase, self.tick, self.deadline = NO_EPISODE, 0, 0
        H, K = self.H, self.K = stages.hidden, stages.k_max
        self.team, self.slot = 0, 0
        self.z = np.zeros(4, np.float32)
        self.d_row = np.zeros(P.N_MAX, np.float32)
        self.vel_body = np.zeros(2, np.float32)
        self.prev_action = np.zeros(2, np.float32)
        self.h = np.zeros((1, H), np.float32)
        self.k, self.rows, self.n0, self.n1 = 0, {}, 0, 0
        self.rel_pos = np.zeros((K, 2), np.float32)
        self.rel_heading = np.zeros(K, np.float32)
        self.have0, self.have1 = np.zeros(K, bool), np.zeros(K, bool)
        self.m0_nbr, self.m1_nbr = np.zeros((1, K, H), np.float32), np.zeros((1, K, H), np.float32)
        self.msg_z, self.msg_v = np.zeros((K, 4), np.float32), np.zeros((K, 2), np.float32)
        self.msg_slot = np.zeros(K, np.int64)
        self.mask = np.zeros((1, K), bool)
        self.edge = None
        self.m0_own = self.m1_own = None
        self._len = {0: P.MSG_HEAD_LEN + 4 * H + P.MSG0_EXTRA_LEN, 1: P.MSG_HEAD_LEN + 4 * H}
        self._head = _MSG_PAYLOAD_HEAD.pack(P.MSG_ENC_F32, 0, H)
        self._mdt = np.dtype(f"<{H}f4")

    def hello(self) -> bytes:
        return _hello(self.board_id, self.stages.contract_version, self.stages.model_hash)

    # ---- frames out
    def _error(self, code: int, about: int, field: int) -> list[bytes]:
        self.errors += 1
        return [_frame(T["ERROR"], _ERROR_FIXED.pack(code, about, field, self.errors & 0xFFFFFFFF))]

    def _send(self, layer: int, m: np.ndarray) -> bytes:
        pay = self._head + m.astype("<f4", copy=False).tobytes()
        if layer == 0:
            pay += self.z.tobytes() + self.vel_body.tobytes() + bytes((self.slot,))
        return _frame(T["NEIGHBOUR_MSG"], _MSG_FIXED.pack(self.tick, layer, self.slot, len(pay)) + pay)

    # ---- frames in
    def feed(self, wire: bytes, now_ms: int) -> list[bytes]:
        try:
            typ, p = _decode(bytes(wire))
        except _Reject as r:
            return self._error(r.code, r.about, r.field)
        if typ == T["EPISODE"]:
            return self._episode(p)
        if typ == T["HELLO"]:  # a host asking again (board.c answers in any phase)
            return [self.hello()]
        if self.phase == NO_EPISODE:
            return self._error(E["ORDER"], typ, NO_FIELD)
        if typ == T["SENSE"]:
            return self._sense(p, now_ms)
        if typ == T["NEIGHBOUR_MSG"]:
            return self._message(p, now_ms)
        return self._error(E["ORDER"], typ, NO_FIELD)  # a board's own frames

    def poll(self, now_ms: int) -> list[bytes]:
        if self.phase not in (WAIT_M0, WAIT_M1):
            return []
        late = (now_ms - self.deadline) & 0xFFFFFFFF  # wrap-safe: the signed 32-bit difference
        if late >= 0x80000000:
            return []
        return self._finish_m0(now_ms) if self.phase == WAIT_M0 else self._finish_m1()

    def _episode(self, p: bytes) -> list[bytes]:
        team = p[0]
        if team > P.N_MAX:  # board.c's check (the decoder has already held team_size to it)
            return self._error(E["RANGE"], T["EPISODE"], F_EPISODE_TEAM_SIZE)
        self.team, self.slot = team, p[1]
        self.z[:] = np.frombuffer(p, "<f4", 4, 2)
        self.d_row[:] = 0
        self.d_row[:team] = np.frombuffer(p, "<f4", team, _EPISODE_FIXED)
        self.h[:] = 0
        self.prev_action[:] = 0
        self.phase = WAIT_SENSE
        return []

    def _sense(self, p: bytes, now_ms: int) -> list[bytes]:
        if self.phase != WAIT_SENSE:
            return self._error(E["ORDER"], T["SENSE"], F_SENSE_TICK)
        torch, c, K = self.torch, self.contract, self.K
        self.tick = int.from_bytes(p[0:4], "little")
        self.vel_body[:] = np.frombuffer(p, "<f4", 2, 4)
        rec = np.frombuffer(p, _NBR, p[_SENSE_COUNT], _SENSE_FIXED)
        pos = torch.from_numpy(rec["rel_pos"].copy())  # (n, 2)
        dist = torch.sqrt((pos**2).sum(-1))
        keep = c.keep_nearest(torch.isfinite(dist), dist, K).numpy()  # the C skips NaN/inf as well
        idx = np.flatnonzero(keep)  # ascending: rows follow the sensed order
        k = self.k = len(idx)
        self.rows = {}
        for r, i in enumerate(idx):
            self.rows.setdefault(int(rec["id"][i]), r)  # the first kept row with that id, as the C
        self.rel_pos[:] = 0
        self.rel_heading[:] = 0
        self.rel_pos[:k] = rec["rel_pos"][idx]
        self.rel_heading[:k] = rec["rel_heading"][idx]
        self.have0[:] = False
        self.have1[:] = False
        self.n0 = self.n1 = 0  # how many of the k kept rows have their m0 / m1
        self.m0_nbr[:] = 0
        self.m1_nbr[:] = 0
        kept = torch.zeros(K, dtype=torch.bool)
        kept[:k] = True
        rp = torch.from_numpy(self.rel_pos)
        with torch.inference_mode():  # cheaper per op than no_grad; the features need no graph
            node = c.build_node(torch.from_numpy(self.vel_body), torch.from_numpy(self.prev_action),
                                torch.from_numpy(self.z), torch.tensor(self.slot), kept,
                                torch.sqrt((rp**2).sum(-1)), rp)
        self.m0_own = self.stages.stage_a(node.numpy()[None])
        self.phase = WAIT_M0
        self.deadline = (now_ms + self.timeout) & 0xFFFFFFFF
        out = [self._send(0, self.m0_own[0])]
        if k == 0:
            out += self._finish_m0(now_ms)
        return out

    def _message(self, p: bytes, now_ms: int) -> list[bytes]:
        tick, layer, sender, n = _MSG_FIXED.unpack_from(p)
        want = self.phase == WAIT_M0 or (self.phase == WAIT_M1 and layer == 1)
        if not want or tick != self.tick:
            return self._error(E["ORDER"], T["NEIGHBOUR_MSG"], F_MSG_TICK)
        r = self.rows.get(sender)
        if r is None or (self.have0 if layer == 0 else self.have1)[r]:
            self.ignored += 1
            return []
        pay = p[_MSG_FIXED.size:_MSG_FIXED.size + n]
        if n < P.MSG_HEAD_LEN:
            return self._error(E["SHORT"], T["NEIGHBOUR_MSG"], F_MSG_PAYLOAD)
        enc, frac, count = _MSG_PAYLOAD_HEAD.unpack_from(pay)
        if enc not in (P.MSG_ENC_F32, P.MSG_ENC_Q16) or count > P.MSG_MAX_ELEMS:
            return self._error(E["RANGE"], T["NEIGHBOUR_MSG"], F_MSG_PAYLOAD)
        elem = 4 if enc == P.MSG_ENC_F32 else 2
        if n != P.MSG_HEAD_LEN + elem * count + (P.MSG0_EXTRA_LEN if layer == 0 else 0):
            return self._error(E["LENGTH"], T["NEIGHBOUR_MSG"], F_MSG_PAYLOAD)
        if enc != P.MSG_ENC_F32 or count != self.H or frac != 0:
            return self._error(E["MODEL"], T["NEIGHBOUR_MSG"], F_MSG_PAYLOAD)
        m = np.frombuffer(pay, self._mdt, 1, P.MSG_HEAD_LEN)[0]
        if layer == 1:
            self.m1_nbr[0, r] = m
            self.have1[r] = True
            self.n1 += 1
            return self._finish_m1() if self.phase == WAIT_M1 and self.n1 == self.k else []
        self.m0_nbr[0, r] = m
        x = P.MSG_HEAD_LEN + 4 * count
        self.msg_z[r] = np.frombuffer(pay, "<f4", 4, x)
        self.msg_v[r] = np.frombuffer(pay, "<f4", 2, x + _MSG0_V_OFF)
        self.msg_slot[r] = pay[x + _MSG0_SLOT_OFF]
        self.have0[r] = True
        self.n0 += 1
        return self._finish_m0(now_ms) if self.n0 == self.k else []

    def _finish_m0(self, now_ms: int) -> list[bytes]:
        torch, K = self.torch, self.K
        mask = self.have0 & (self.msg_slot < self.team)  # kept (rows >= k never have m0), arrived, in team
        mask[self.k:] = False
        self.mask[0] = mask
        d_des = np.where(mask, self.d_row[np.minimum(self.msg_slot, P.N_MAX - 1)], 0).astype(np.float32)
        t = torch.from_numpy
        m2 = mask[:, None]  # masked rows as zeros (the C skips them; inf * 0 would be NaN)
        with torch.inference_mode():
            zero = np.float32(0)
            edge = self.contract.build_edges(
                t(mask), t(np.where(m2, self.rel_pos, zero)), t(np.where(mask, self.rel_heading, zero)),
                t(self.vel_body), t(np.where(m2, self.msg_v, zero)), t(np.where(m2, self.msg_z, zero)),
                t(d_des))
        self.edge = edge.numpy().reshape(1, K, -1)
        self.m1_own = self.stages.stage_b(self.m0_own, self.m0_nbr, self.edge, self.mask)
        out = [self._send(1, self.m1_own[0])]
        self.phase = WAIT_M1
        self.deadline = (now_ms + self.timeout) & 0xFFFFFFFF
        if self.n1 == self.k:
            out += self._finish_m1()
        return out

    def _finish_m1(self) -> list[bytes]:
        mask1 = self.mask & self.have1[None]  # dropped from layer 1 if m1 is late
        act, h = self.stages.stage_c(self.m1_own, self.m1_nbr, self.edge, mask1, self.h)
        self.h[:] = h
        self.prev_action[:] = act[0]
        self.phase = WAIT_SENSE
        return [_frame(T["ACTION"], struct.pack("<I", self.tick) + self.prev_action.astype("<f4").tobytes())]


def open_engine(backend: str, model: Path, board_id: int, layer_timeout_ms: int) -> Engine:
    """An engine of `backend` ("native" | "onnx" | "torch") on `model`: an export folder (native,
    onnx), or a checkpoint .pt or an export folder whose manifest names it (torch)."""
    model = Path(model)
    if backend == "native":
        return NativeEngine(model, board_id, layer_timeout_ms)
    if backend == "onnx":
        return PyEngine(OnnxStages(model), board_id, layer_timeout_ms)
    if backend == "torch":
        return PyEngine(TorchStages(model), board_id, layer_timeout_ms)
    raise EngineInputError(f"backend {backend!r}: expected one of {', '.join(BACKENDS)}")
