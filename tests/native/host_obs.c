/*
 * host_obs.c - host-only harness for tests/test_obs.py (never built for a board): one robot's
 * observation from flat arrays, with the received messages indexed like the sensed list (a board
 * matches them by sender id; here the test has already done so).
 */
#include "obs.h"

int host_k_max(void) { return POLICY_K_MAX; }
int host_node_dim(void) { return POLICY_NODE_DIM; }
int host_edge_dim(void) { return POLICY_EDGE_DIM; }

int host_observe(int n, const float *rel_pos, const float *rel_heading, const float vel_body[2],
                 const float prev_action[2], const float z[4], const float target[2], const float *msg_v,
                 const float *msg_z, const uint8_t *msg_slot, const float *msg_q, const uint8_t *have_by_nbr,
                 const float own_q[2], int team_size, uint8_t keep[POLICY_K_MAX], float *node, float *edge,
                 uint8_t mask[POLICY_K_MAX])
{
    obs_nbr_t nbr[64];
    obs_msg0_t msg[POLICY_K_MAX];
    uint8_t have[POLICY_K_MAX];
    int i, q, k;
    if (n > 64) {
        return -1;
    }
    for (i = 0; i < n; ++i) {
        nbr[i].id = (uint8_t)i;
        nbr[i].rel_pos[0] = rel_pos[2 * i];
        nbr[i].rel_pos[1] = rel_pos[2 * i + 1];
        nbr[i].rel_heading = rel_heading[i];
    }
    k = obs_keep_nearest(nbr, n, keep);
    for (i = 0; i < k; ++i) {
        int j = keep[i];
        msg[i].v_body[0] = msg_v[2 * j];
        msg[i].v_body[1] = msg_v[2 * j + 1];
        for (q = 0; q < 4; ++q) {
            msg[i].z[q] = msg_z[4 * j + q];
        }
        msg[i].slot = msg_slot[j];
        msg[i].q[0] = msg_q[2 * j];
        msg[i].q[1] = msg_q[2 * j + 1];
        have[i] = have_by_nbr[j];
    }
    obs_node(vel_body, prev_action, z, target, nbr, keep, k, node);
    obs_edges(vel_body, nbr, keep, k, msg, have, own_q, team_size, edge, mask);
    return k;
}

void host_quantize(const float *x, int n, int frac, int16_t *q) { obs_quantize(x, n, frac, q); }
void host_quantize_edge(const float *x, int n, int frac, int32_t *q) { obs_quantize_edge(x, n, frac, q); }
