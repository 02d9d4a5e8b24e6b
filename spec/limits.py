"""Sizes every side of the system shares, defined once: the world, the wire and the firmware.

Low in the dependency order on purpose (it imports nothing), so the world (hil_sim), the wire
(spec/protocol.py, whose generator writes them into firmware/core/protocol_defs.h for the C)
and the observation contract (trainer/contract.py) all import these instead of typing them.
A model's own sizes (K_MAX) are the contract's, not these.
"""

LATENT_DIM = 4  # numbers in a robot's latent code z_i (world, contract, EPISODE and layer-0 message)
# largest team on the wire: an EPISODE's team_size (ids, slots and counts are u8, and a slot is
# never 0xFF, the layer-0 message's "no proposal")
TEAM_MAX = 254
SENSE_MAX = 32  # neighbours one SENSE frame lists, the nearest first; a board keeps the nearest K_MAX
# the export's quantization schemes -> the POLICY_SCHEME code policy_contract.h gives the C
# (f32 float; w8a32 int8 weights, float activations; int8 integer only, for cores without an FPU)
SCHEMES = {"f32": 1, "w8a32": 2, "int8": 3}
