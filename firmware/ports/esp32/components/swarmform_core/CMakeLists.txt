# firmware/core + ports/common + the exported policy, from SWARMFORM_POLICY (environment or -D).
set(FW ${COMPONENT_DIR}/../../../..)
if(DEFINED ENV{SWARMFORM_POLICY} AND NOT SWARMFORM_POLICY)
  set(SWARMFORM_POLICY $ENV{SWARMFORM_POLICY})
endif()
# The ESP32-C3 (RV32IMC) has no FPU: only the integer-only int8 scheme suits it.  The classic
# ESP32 (Xtensa LX6) has a single-precision FPU: f32 and w8a32 are fine there.
# (Not in IDF's early expansion pass, a script run that sees no -D cache variables.)
include(${FW}/ports/common/swarmform_policy.cmake)
if(CMAKE_BUILD_EARLY_EXPANSION)
elseif(IDF_TARGET STREQUAL "esp32")
  swarmform_policy("${SWARMFORM_POLICY}" "ESP32" esp32 ON)
else()
  swarmform_policy("${SWARMFORM_POLICY}" "${IDF_TARGET}" esp32c3 OFF) # esp32c3, or a chip not tried
endif()
file(GLOB NN_SRC ${FW}/core/nn/*.c)
idf_component_register(
  SRCS ${FW}/core/board.c ${FW}/core/obs.c ${FW}/core/placement.c ${FW}/core/shape.c ${FW}/core/handshake.c ${FW}/core/safety.c ${FW}/core/protocol.c ${FW}/core/cobs.c ${FW}/core/crc16.c
       ${FW}/core/policy_io.c ${FW}/core/policy.c ${FW}/core/mixer.c ${NN_SRC} ${SWARMFORM_POLICY}/policy_model.c
       ${FW}/ports/common/port_loop.c ${FW}/ports/common/frame_route.c ${FW}/ports/common/drive.c
       ${FW}/ports/common/channel_turns.c
  INCLUDE_DIRS ${FW}/core ${FW}/ports/common ${SWARMFORM_POLICY})
# the radio channel preset (menuconfig) picks channel.h's figures, for channel_turns.c and main.c alike
if(CONFIG_SWARMFORM_CHANNEL_ESPNOW_6M)
  target_compile_definitions(${COMPONENT_LIB} PUBLIC SWARMFORM_CHANNEL_ESPNOW_6M)
elseif(CONFIG_SWARMFORM_CHANNEL_ESPNOW_24M)
  target_compile_definitions(${COMPONENT_LIB} PUBLIC SWARMFORM_CHANNEL_ESPNOW_24M)
endif()
# no fused multiply-add (the LX6 has madd.s): float features give the same bits as on the host (obs.c)
target_compile_options(${COMPONENT_LIB} PRIVATE -ffp-contract=off)
