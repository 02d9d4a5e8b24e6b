"""The observation contract as C: `policy_contract.h`, generated from this room's tables.

Everything a board's observation builder and state machine need that does not depend on the
weights: contract version, feature dimensions and table (offsets, sizes, scales), the team and
neighbour limits of a model, the world constants the builder uses, and the quantization scheme
codes.  `swarmform export` writes it beside policy_model.h (which includes it); a host board whose
policy stages come from Python is built against it too (toolchain/board_lib.py), so no C file
types a contract number by hand.
"""

from __future__ import annotations

from swarmform.spec import features
from swarmform.spec.limits import SCHEMES
from swarmform.spec.world import DEFAULT

from . import placement, safety

FILE = "policy_contract.h"


def c_float(v: float) -> str:
    s = f"{float(v):.9g}"  # 9 significant digits round-trip any float32
    if not any(c in s for c in ".en"):
        s += ".0"
    return s + "f"


def define(name: str, value) -> str:
    if isinstance(value, bool):
        value = int(value)
    if isinstance(value, float):
        value = c_float(value)
    return f"#define {name} {value}"


def _table(prefix: str, rows) -> list[str]:
    lines = [f"/* {prefix.lower()} features, in order (raw value / scale):"]
    lines += [f" *   [{off:2d}..{off + size - 1:2d}] {name:<12} / {scale:<10.6g} {doc}"
              for name, off, size, scale, doc in rows]
    lines.append(" */")
    for name, off, size, scale, _ in rows:
        key = f"POLICY_{prefix}_{name.upper()}"
        lines += [define(f"{key}_OFFSET", off), define(f"{key}_SIZE", size),
                  define(f"{key}_SCALE", float(scale))]
    return lines


def header() -> str:
    """policy_contract.h's text (deterministic)."""
    L = ["/*",
         f" * {FILE} - GENERATED from trainer/contract.py (trainer/contract_c.py); do not edit.",
         " * The observation contract and the limits of a model, for firmware/core.",
         " */",
         "#ifndef POLICY_CONTRACT_H", "#define POLICY_CONTRACT_H", "",
         "/* quantization schemes (policy_model.h's POLICY_SCHEME is one of these) */"]
    L += [define(f"POLICY_SCHEME_{name.upper()}", code) for name, code in SCHEMES.items()]
    L += ["", define("POLICY_CONTRACT_VERSION", features.CONTRACT_VERSION), "",
          "/* dimensions */",
          define("POLICY_NODE_DIM", features.NODE_DIM), define("POLICY_EDGE_DIM", features.EDGE_DIM),
          "/* target (own slot's point) is clipped to this length, metres */",
          define("POLICY_TARGET_CLIP", features.TARGET_CLIP),
          "/* the most neighbours a board processes; beyond it the nearest POLICY_K_MAX are kept */",
          define("POLICY_K_MAX", features.K_MAX), define("POLICY_ACT_DIM", 2),
          "/* the oldest neighbour message used, in ticks (own tick - sender's tick); older: masked */",
          define("POLICY_A_MAX", features.A_MAX), "",
          f"/* observation contract v{features.CONTRACT_VERSION} */"]
    L += _table("NODE", features.table_rows(features.NODE_FEATURES))
    L += _table("EDGE", features.table_rows(features.EDGE_FEATURES))
    L += ["/* world constants the observation builder uses (spec/world.py), metres, seconds */",
          define("POLICY_WORLD_DT", DEFAULT.dt), define("POLICY_WORLD_V_MAX", DEFAULT.v_max),
          define("POLICY_WORLD_D", DEFAULT.d), define("POLICY_WORLD_R_COMM", DEFAULT.r_comm),
          define("POLICY_WORLD_CONTACT_DIST", DEFAULT.contact_dist),
          define("POLICY_WORLD_NEAR_DIST", features.NEAR_DIST),
          define("POLICY_WORLD_RISK_NEAR_CAP", features.RISK_NEAR_CAP),
          define("POLICY_WORLD_DTHETA_MAX", DEFAULT.dtheta_max), "",
          "/* the slot-swap handshake (trainer/placement.py, firmware/core/placement.c): the gain a swap",
          " * must bring (m^2), and the ticks after the proposals a swap waits for, then stays open */",
          define("POLICY_SWAP_MARGIN", placement.SWAP_MARGIN * DEFAULT.d ** 2),
          define("POLICY_SWAP_DECIDED", f"{placement.SWAP_DECIDED}u"),
          define("POLICY_SWAP_PENDING_TICKS", f"{placement.SWAP_PENDING_TICKS}u"),
          "/* a blocked board (its safety layer changed its command this many ticks running, this far",
          " * from its point, m): a swap with it needs a gain above the blocked margin (m^2) */",
          define("POLICY_SWAP_BLOCKED_TICKS", f"{placement.BLOCKED_TICKS}u"),
          define("POLICY_SWAP_BLOCKED_FAR", placement.BLOCKED_FAR * DEFAULT.d),
          define("POLICY_SWAP_BLOCKED_MARGIN", placement.BLOCKED_MARGIN * DEFAULT.d ** 2), "",
          "/* the safety layer (trainer/safety.py, firmware/core/safety.c): keep-out radius and check",
          " * range (m), the weight of a turn change, the candidate grids of u and w */",
          define("POLICY_SAFETY_RADIUS", safety.safe_radius(DEFAULT)),
          define("POLICY_SAFETY_CHECK_RANGE", safety.CHECK_RANGE),
          define("POLICY_SAFETY_TURN_COST", safety.TURN_COST),
          define("POLICY_SAFETY_U_GRID", ", ".join(c_float(x) for x in safety.U_GRID)),
          define("POLICY_SAFETY_W_GRID", ", ".join(c_float(x) for x in safety.W_GRID)), "",
          "#endif /* POLICY_CONTRACT_H */", ""]
    return "\n".join(L)
