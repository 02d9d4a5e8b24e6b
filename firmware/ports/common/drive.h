/*
 * drive.h - the wheel wiring every robot port shares: a differential drive with one PWM input
 * and one direction input per wheel (DRV8833- / TB6612-style in PWM + DIR mode).
 *
 * drive_init fills the mixer geometry from the robot's own numbers (board_config.h) and the
 * world's limits (policy_contract.h), so a board asks its wheels for exactly the body motion the
 * policy was trained on; drive_command turns one ACTION into each wheel's direction pin level and
 * duty in [0, 1].  What is left to a port is its PWM peripheral: two writes per wheel.
 */
#ifndef DRIVE_H
#define DRIVE_H

#include "mixer.h"

typedef struct {
    mixer_geometry_t geometry;
    int invert[2]; /* 1 for a wheel whose motor is mounted mirrored (left, right) */
} drive_t;

/* One wheel's command: level for its direction pin, duty in [0, 1] for its PWM pin. */
typedef struct {
    int forward;
    float duty;
} drive_wheel_t;

/* MIXER_OK, or the MIXER_BAD_* of the first geometry value that is not a finite positive number
 * (then the port must keep its wheels off). */
int drive_init(drive_t *d, float wheel_base, float wheel_radius, float wheel_omega_max, int invert_left,
               int invert_right);

/* The ACTION (u, w) as the two wheels' commands (left, right); a NaN component counts as 0. */
void drive_command(const drive_t *d, float u, float w, drive_wheel_t wheels[2]);

#endif /* DRIVE_H */
