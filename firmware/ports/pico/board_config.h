/*
 * board_config.h - pins and robot geometry of the pico port.  Edit for your robot; every value
 * can also be set with -D (target_compile_definitions) without editing.
 */
#ifndef BOARD_CONFIG_H
#define BOARD_CONFIG_H

#ifndef SWARMFORM_BOARD_ID
#define SWARMFORM_BOARD_ID 0x0001u /* HELLO's board id; the host maps it to a robot */
#endif

/* The link's rate and the layer timeout come from ports/common/link_timing.h, which spec/link_timing.py
 * generates from the wire format: a layer of K_MAX neighbours' messages on this link, with a
 * margin, such that two layers and the board's compute fit the 100 ms tick.  The export's message
 * size (policy_model.h's POLICY_MSG_ELEM_BYTES) picks the figure. */
#include "policy_model.h"
#include "link_timing.h"

#ifndef SWARMFORM_LAYER_TIMEOUT_MS /* how long a layer waits for neighbours' messages */
#ifdef SWARMFORM_LINK_UART
#define SWARMFORM_LAYER_TIMEOUT_MS LINK_UART0_LAYER_TIMEOUT_MS /* 35 ms at int8 */
#else
#define SWARMFORM_LAYER_TIMEOUT_MS LINK_USB_CDC_LAYER_TIMEOUT_MS /* 13 ms at int8 */
#endif
#endif

/* UART0 link (SWARMFORM_LINK_UART): GP0 = TX, GP1 = RX, the SDK's default UART0 pins.  Received
 * bytes go from the RX FIFO (32 bytes: 0.35 ms at 921600) into a ring of LINK_RX_BUFFER_BYTES by
 * the UART0 interrupt, so no byte is lost while the loop computes or writes. */
#define LINK_UART_TX_PIN 0u
#define LINK_UART_RX_PIN 1u
#define LINK_UART_BAUD LINK_UART0_BAUD /* 921600 8N1: 920,810 baud from clk_peri = 125 MHz */
#define LINK_UART_RX_RING LINK_RX_BUFFER_BYTES /* a power of two */

/* Motor driver with one PWM input and one direction input per wheel (DRV8833-/TB6612-style in
 * PWM + DIR mode).  GP2/GP3 are PWM slice 1 channels A/B: both wheels share one slice, so one
 * wrap and one frequency. */
#define LEFT_PWM_PIN 2u
#define RIGHT_PWM_PIN 3u
#define LEFT_DIR_PIN 4u
#define RIGHT_DIR_PIN 5u
#define LEFT_DIR_INVERT 0  /* 1 when the left motor is mounted mirrored */
#define RIGHT_DIR_INVERT 1 /* a differential drive's motors face each other */
#define PWM_WRAP 4999u /* counter top: 25 kHz at the RP2040's 125 MHz, 30 kHz at the RP2350's 150 MHz */

/* Geometry (core/mixer.h): metres, rad/s.  v_max and yaw_rate_max are the world's, from the
 * exported header; wheel_omega_max is the motor's top speed under load at full duty. */
#define ROBOT_WHEEL_BASE 0.08f
#define ROBOT_WHEEL_RADIUS 0.02f
#define ROBOT_WHEEL_OMEGA_MAX 60.0f

#endif /* BOARD_CONFIG_H */
