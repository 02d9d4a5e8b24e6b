/*
 * mixer.h - the action (u, w) to differential-drive wheel commands.
 *
 * The world (hil_sim) moves a robot at u * v_max forward and turns it by w * dtheta_max per step
 * of dt, so the board asks its wheels for the same body motion: forward speed v = u v_max and
 * yaw rate r = w yaw_rate_max, then each wheel's rim speed v -/+ r L / 2, as a fraction of the
 * motor's top wheel speed.  When a wheel would exceed it, both are scaled by the same factor:
 * the path's curvature (the turn) is kept and the robot slows, which is what keeps formation.
 */
#ifndef MIXER_H
#define MIXER_H

/* A robot's geometry and limits; all positive. */
typedef struct {
    float wheel_base;      /* metres between the two wheels' contact points */
    float wheel_radius;    /* metres */
    float v_max;           /* m/s at u = 1: the world's v_max (POLICY_WORLD_V_MAX) */
    float yaw_rate_max;    /* rad/s at w = 1: POLICY_WORLD_DTHETA_MAX / POLICY_WORLD_DT */
    float wheel_omega_max; /* rad/s of a wheel at command 1 (the motor's top speed under load) */
} mixer_geometry_t;

/* Field indices for mixer_check's answer. */
#define MIXER_OK 0
#define MIXER_BAD_WHEEL_BASE 1
#define MIXER_BAD_WHEEL_RADIUS 2
#define MIXER_BAD_V_MAX 3
#define MIXER_BAD_YAW_RATE_MAX 4
#define MIXER_BAD_WHEEL_OMEGA_MAX 5

/* MIXER_OK, or the first parameter that is not a finite positive number. */
int mixer_check(const mixer_geometry_t *g);

/* Wheel commands (left, right) in [-1, 1] of wheel_omega_max, positive = forward.  u and w are
 * clipped to [-1, 1]; a NaN command stops the robot.  Returns 1 when the wheels were scaled down
 * to fit, 0 otherwise. */
int mixer_mix(const mixer_geometry_t *g, float u, float w, float wheels[2]);

/* The body motion a pair of wheel commands gives (v m/s, r rad/s): the inverse, for odometry. */
void mixer_unmix(const mixer_geometry_t *g, const float wheels[2], float *v, float *r);

#endif /* MIXER_H */
