/*
 * safety.c - the safety layer on one board (safety.h).
 */
#include "safety.h"

#ifndef POLICY_SAFETY_RADIUS
#error "policy_contract.h predates the safety layer (protocol v3): export the model again (swarmform export)"
#endif

static const float U_GRID[] = {POLICY_SAFETY_U_GRID};
static const float W_GRID[] = {POLICY_SAFETY_W_GRID};
#define N_U ((int)(sizeof U_GRID / sizeof U_GRID[0]))
#define N_W ((int)(sizeof W_GRID / sizeof W_GRID[0]))

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

/* Whether the step of command (u, w) keeps clear of every near neighbour. */
static int is_safe(const obs_nbr_t *nbr, int n, float u, float w)
{
    const float r2 = POLICY_SAFETY_RADIUS * POLICY_SAFETY_RADIUS;
    const float c2 = POLICY_SAFETY_CHECK_RANGE * POLICY_SAFETY_CHECK_RANGE;
    const float step = u * POLICY_WORLD_V_MAX * POLICY_WORLD_DT;
    float sn, cs, s[2];
    int j;
    obs_sincos(w * POLICY_WORLD_DTHETA_MAX, &sn, &cs);
    s[0] = step * cs;
    s[1] = step * sn;
    for (j = 0; j < n; ++j) {
        const float px = nbr[j].rel_pos[0], py = nbr[j].rel_pos[1];
        const float p2 = px * px + py * py;
        if (p2 >= c2) {
            continue; /* too far to reach in one step */
        }
        if (p2 < r2) {
            if (px * s[0] + py * s[1] > 0.0f) {
                return 0; /* already inside R: not one step closer */
            }
        } else {
            const float dx = px - s[0], dy = py - s[1];
            if (dx * dx + dy * dy < r2) {
                return 0;
            }
        }
    }
    return 1;
}

int safety_filter(const obs_nbr_t *nbr, int n, float action[2])
{
    const float u = clampf(action[0], -1.0f, 1.0f), w = clampf(action[1], -1.0f, 1.0f);
    float best = 0.0f, bu = 0.0f, bw = w;
    int found = 0, k, i;
    action[0] = u;
    action[1] = w;
    if (is_safe(nbr, n, u, w)) {
        return 0;
    }
    for (k = -1; k < N_W; ++k) { /* k = -1: the command's own turn */
        const float cw = k < 0 ? w : W_GRID[k];
        for (i = 0; i < N_U; ++i) {
            const float du = U_GRID[i] - u, dw = cw - w;
            const float cost = du * du + POLICY_SAFETY_TURN_COST * dw * dw;
            if ((!found || cost < best) && is_safe(nbr, n, U_GRID[i], cw)) {
                found = 1;
                best = cost;
                bu = U_GRID[i];
                bw = cw;
            }
        }
    }
    action[0] = bu; /* u = 0 is always safe, so found is 1 here */
    action[1] = bw;
    return 1;
}
