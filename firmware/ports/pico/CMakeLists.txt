# The pico port: the board core + an exported policy as a Pico SDK 2.x application.
#   cmake -S firmware/ports/pico -B build/pico -DPICO_BOARD=pico|pico2 -DSWARMFORM_POLICY=<export dir>
#         [-DSWARMFORM_LINK=usb|uart] [-DSWARMFORM_BOARD_ID=N]
#   cmake --build build/pico        -> build/pico/swarmform_pico.uf2
cmake_minimum_required(VERSION 3.13)

if(NOT DEFINED PICO_SDK_PATH AND DEFINED ENV{PICO_SDK_PATH})
  set(PICO_SDK_PATH $ENV{PICO_SDK_PATH})
endif()
if(NOT PICO_SDK_PATH OR NOT EXISTS ${PICO_SDK_PATH}/external/pico_sdk_import.cmake)
  message(FATAL_ERROR "set PICO_SDK_PATH (environment or -D) to a Pico SDK 2.x checkout")
endif()
set(PICO_BOARD pico CACHE STRING "pico (RP2040) or pico2 (RP2350)")
include(${PICO_SDK_PATH}/external/pico_sdk_import.cmake) # must come before project()

project(swarmform_pico C CXX ASM)
set(CMAKE_C_STANDARD 11) # the SDK headers use C11 static_assert; the core is C99 and builds as C11 too
pico_sdk_init()

set(SWARMFORM_POLICY "" CACHE PATH "a `swarmform export` folder (policy_contract.h, policy_model.h/.c)")
set(SWARMFORM_LINK usb CACHE STRING "host link: usb (USB CDC) or uart (UART0 on GP0/GP1)")
set(SWARMFORM_BOARD_ID 1 CACHE STRING "the board id HELLO reports")
set(SWARMFORM_CORE 1 CACHE STRING "core the port loop runs on: 1 (core 0 keeps USB), or 0 (one core: emulators)")
set(SWARMFORM_LAYER_TIMEOUT_MS "" CACHE STRING "override board_config.h's layer timeout (ms)")
set(SWARMFORM_COPY_TO_RAM OFF CACHE BOOL "copy the whole image to SRAM at boot and run it there (copy_to_ram)")
# The scheme must suit the chip: the RP2040 (Cortex-M0+) and the RP2350's RISC-V cores (Hazard3)
# have no FPU, so only int8; the RP2350's Cortex-M33 (rp2350-arm-s, PICO_BOARD=pico2's default)
# has a single-precision FPU, so f32 and w8a32 run too.
include(${CMAKE_CURRENT_LIST_DIR}/../common/swarmform_policy.cmake)
if(PICO_PLATFORM STREQUAL "rp2040")
  swarmform_policy("${SWARMFORM_POLICY}" "RP2040" rp2040 OFF)
elseif(PICO_PLATFORM STREQUAL "rp2350-riscv")
  swarmform_policy("${SWARMFORM_POLICY}" "RP2350 (RISC-V cores)" rp2350 OFF)
else()
  swarmform_policy("${SWARMFORM_POLICY}" "RP2350 (Cortex-M33)" rp2350 ON)
endif()
message(STATUS "swarmform: PICO_BOARD=${PICO_BOARD} (${PICO_PLATFORM}), link ${SWARMFORM_LINK}, "
               "loop on core ${SWARMFORM_CORE}")

set(FW ${CMAKE_CURRENT_LIST_DIR}/../..)
file(GLOB NN_SRC ${FW}/core/nn/*.c)
add_executable(swarmform_pico
  main.c
  ${FW}/ports/common/port_loop.c ${FW}/ports/common/frame_route.c ${FW}/ports/common/drive.c
  ${FW}/core/board.c ${FW}/core/obs.c ${FW}/core/placement.c ${FW}/core/shape.c ${FW}/core/handshake.c ${FW}/core/safety.c ${FW}/core/protocol.c ${FW}/core/cobs.c ${FW}/core/crc16.c
  ${FW}/core/policy_io.c ${FW}/core/policy.c ${FW}/core/mixer.c ${NN_SRC}
  ${SWARMFORM_POLICY}/policy_model.c)
target_include_directories(swarmform_pico PRIVATE ${CMAKE_CURRENT_LIST_DIR} ${FW}/core ${FW}/ports/common
                           ${SWARMFORM_POLICY})
target_compile_definitions(swarmform_pico PRIVATE SWARMFORM_BOARD_ID=${SWARMFORM_BOARD_ID}u)
# no fused multiply-add (the RP2350's M33 has vfma): float features give the host's bits (obs.c)
target_compile_options(swarmform_pico PRIVATE -ffp-contract=off)
if(NOT SWARMFORM_LAYER_TIMEOUT_MS STREQUAL "")
  target_compile_definitions(swarmform_pico PRIVATE SWARMFORM_LAYER_TIMEOUT_MS=${SWARMFORM_LAYER_TIMEOUT_MS}u)
endif()
target_link_libraries(swarmform_pico pico_stdlib hardware_pwm hardware_uart m) # m: ldexpf
if(SWARMFORM_CORE STREQUAL "1")
  target_link_libraries(swarmform_pico pico_multicore)
elseif(SWARMFORM_CORE STREQUAL "0")
  # core 0's stack is the top of SCRATCH_Y and, with core 1 unused, grows into SCRATCH_X: 8 KB for
  # the loop's deepest chain (about 3 KB)
  target_compile_definitions(swarmform_pico PRIVATE SWARMFORM_LOOP_ON_CORE0=1)
else()
  message(FATAL_ERROR "SWARMFORM_CORE must be 0 or 1, not '${SWARMFORM_CORE}'")
endif()

if(SWARMFORM_LINK STREQUAL "uart")
  # UART0 carries the protocol, so stdio must stay off it (and off USB: nothing prints).
  target_compile_definitions(swarmform_pico PRIVATE SWARMFORM_LINK_UART=1)
  # Nothing in a UART image needs a timer callback: the loop polls the clock (link_read spins on
  # UARTFR and the deadline), so the SDK's default alarm pool (384 B of static RAM) goes, and
  # sleep_ms busy-waits.  The USB image keeps it: stdio_usb runs its task from an alarm.
  target_compile_definitions(swarmform_pico PRIVATE PICO_TIME_DEFAULT_ALARM_POOL_DISABLED=1)
  pico_enable_stdio_uart(swarmform_pico 0)
  pico_enable_stdio_usb(swarmform_pico 0)
elseif(SWARMFORM_LINK STREQUAL "usb")
  pico_enable_stdio_usb(swarmform_pico 1)
  pico_enable_stdio_uart(swarmform_pico 0) # nothing but frames on the link
else()
  message(FATAL_ERROR "SWARMFORM_LINK must be usb or uart, not '${SWARMFORM_LINK}'")
endif()

if(SWARMFORM_COPY_TO_RAM)
  pico_set_binary_type(swarmform_pico copy_to_ram) # code runs from SRAM: no XIP fetches in a tick
endif()
pico_add_extra_outputs(swarmform_pico) # .uf2 (drag onto RPI-RP2 / RP2350), .bin, .hex, .dis, .map
