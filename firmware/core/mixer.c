#include "mixer.h"

#include <math.h>

static int positive(float x) { return x > 0.0f && x < INFINITY; }

int mixer_check(const mixer_geometry_t *g)
{
    if (!positive(g->wheel_base)) {
        return MIXER_BAD_WHEEL_BASE;
    }
    if (!positive(g->wheel_radius)) {
        return MIXER_BAD_WHEEL_RADIUS;
    }
    if (!positive(g->v_max)) {
        return MIXER_BAD_V_MAX;
    }
    if (!positive(g->yaw_rate_max)) {
        return MIXER_BAD_YAW_RATE_MAX;
    }
    if (!positive(g->wheel_omega_max)) {
        return MIXER_BAD_WHEEL_OMEGA_MAX;
    }
    return MIXER_OK;
}

static float clip1(float x)
{
    if (x != x) {
        return 0.0f; /* NaN: stop */
    }
    return x < -1.0f ? -1.0f : (x > 1.0f ? 1.0f : x);
}

int mixer_mix(const mixer_geometry_t *g, float u, float w, float wheels[2])
{
    const float v = clip1(u) * g->v_max, r = clip1(w) * g->yaw_rate_max;
    const float rim = g->wheel_radius * g->wheel_omega_max; /* m/s of a wheel at command 1 */
    float left = (v - 0.5f * r * g->wheel_base) / rim, right = (v + 0.5f * r * g->wheel_base) / rim;
    float peak = fabsf(left) > fabsf(right) ? fabsf(left) : fabsf(right);
    if (peak > 1.0f) {
        left /= peak;
        right /= peak;
        wheels[0] = clip1(left); /* the division can land a hair past 1 */
        wheels[1] = clip1(right);
        return 1;
    }
    wheels[0] = left;
    wheels[1] = right;
    return 0;
}

void mixer_unmix(const mixer_geometry_t *g, const float wheels[2], float *v, float *r)
{
    const float rim = g->wheel_radius * g->wheel_omega_max;
    *v = 0.5f * (wheels[0] + wheels[1]) * rim;
    *r = (wheels[1] - wheels[0]) * rim / g->wheel_base;
}
