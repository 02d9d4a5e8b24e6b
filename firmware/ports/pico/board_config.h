/*
 * board_config.h - pins and robot geometry of the pico port.  Edit for your robot; every value
 * can also be set with -D (target_compile_definitions) without editing.
 */
#ifndef BOARD_CONFIG_H
#define BOARD_CONFIG_H

#ifndef SWARMFORM_BOARD_ID
#define SWARMFORM_BOARD_ID 0x0001u /* HELLO's board id; the host maps it to a robot */
#endif
#ifndef SWARMFORM_LAYER_TIMEOUT_MS
#define SWARMFORM_LAYER_TIMEOUT_MS 20u /* how long a layer waits for neighbours' messages */
#endif

/* UART0 link (SWARMFORM_LINK_UART): GP0 = TX, GP1 = RX, the SDK's default UART0 pins. */
#define LINK_UART_TX_PIN 0u
#define LINK_UART_RX_PIN 1u
#define LINK_UART_BAUD 115200u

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
