/* board_config.h - robot geometry and PWM of the esp32 port (pins: menuconfig, Kconfig.projbuild). */
#ifndef BOARD_CONFIG_H
#define BOARD_CONFIG_H

/* Geometry (core/mixer.h), metres and rad/s; v_max and the yaw rate come from policy_model.h. */
#define ROBOT_WHEEL_BASE 0.08f
#define ROBOT_WHEEL_RADIUS 0.02f
#define ROBOT_WHEEL_OMEGA_MAX 60.0f /* the motor's top wheel speed under load at full duty */
#define LEFT_DIR_INVERT 0
#define RIGHT_DIR_INVERT 1 /* a differential drive's motors face each other */

/* LEDC: 20 kHz (above hearing) at 10 bits fits the 80 MHz APB clock on esp32 and esp32c3. */
#define PWM_FREQ_HZ 20000u
#define PWM_BITS LEDC_TIMER_10_BIT
#define PWM_MAX 1023u

#define LOOP_STACK_BYTES 16384u /* port_loop + a tick's deepest chain; the default main task has 3.5 KB */

#endif /* BOARD_CONFIG_H */
