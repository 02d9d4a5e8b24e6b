/*
 * drive.c - see drive.h.  The world's limits come from the exported contract header:
 * v_max = POLICY_WORLD_V_MAX and yaw_rate_max = POLICY_WORLD_DTHETA_MAX / POLICY_WORLD_DT.
 */
#include "drive.h"

#include "policy_contract.h"

int drive_init(drive_t *d, float wheel_base, float wheel_radius, float wheel_omega_max, int invert_left,
               int invert_right)
{
    d->geometry.wheel_base = wheel_base;
    d->geometry.wheel_radius = wheel_radius;
    d->geometry.v_max = POLICY_WORLD_V_MAX;
    d->geometry.yaw_rate_max = POLICY_WORLD_DTHETA_MAX / POLICY_WORLD_DT;
    d->geometry.wheel_omega_max = wheel_omega_max;
    d->invert[0] = invert_left != 0;
    d->invert[1] = invert_right != 0;
    return mixer_check(&d->geometry);
}

void drive_command(const drive_t *d, float u, float w, drive_wheel_t wheels[2])
{
    float cmd[2];
    int i;
    mixer_mix(&d->geometry, u, w, cmd); /* clipped to [-1, 1]; NaN stops */
    for (i = 0; i < 2; ++i) {
        wheels[i].forward = (cmd[i] >= 0.0f) != d->invert[i];
        wheels[i].duty = cmd[i] >= 0.0f ? cmd[i] : -cmd[i];
    }
}
