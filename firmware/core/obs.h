/*
 * obs.h - the observation builder: what robot i's policy sees, built on the board from what it
 * senses and receives (trainer/contract.py build_node / build_edges, tested against them).
 *
 * A tick: obs_keep_nearest picks the nearest POLICY_K_MAX of the sensed neighbours; obs_node
 * builds the node features from those (before stage a: only own odometry and sensing); once the
 * neighbours' layer-0 messages are in, obs_edge builds one edge row per kept neighbour that has a
 * usable message (the others stay zero with mask 0: dropped from the layer, as the contract's mask
 * drops them), and obs_set_age writes the msg_age column: the age of the layer-0 message for
 * stage b, then of the layer-1 message for stage c (trainer.contract.with_age).  obs_edges is the
 * whole-table form with every message fresh (msg_age 0, build_edges with msg_age None).  Feature
 * order and scales are policy_model.h's (generated from the contract), so a changed contract
 * changes this build, not this file.  Features are float here; the int8 scheme quantizes them
 * with obs_quantize.
 */
#ifndef OBS_H
#define OBS_H

#include <stdint.h>

#include "policy_model.h"
#include "protocol_defs.h"

/* One sensed neighbour (a SENSE record): body frame of the sensing robot. */
typedef struct {
    uint8_t id;
    float rel_pos[2];  /* p_j - p_i, metres */
    float rel_heading; /* theta_j - theta_i, radians */
} obs_nbr_t;

/* What a neighbour's layer-0 message adds (besides m0). */
typedef struct {
    float v_body[2]; /* its velocity in its own body frame, m/s */
    float z[PROTO_LATENT_DIM];
    uint8_t slot;    /* the slot it holds */
    float q[2];      /* that slot's point, metres */
} obs_msg0_t;

/* sin and cos of an angle |x| <= 4 pi from + - * only: the same bits on every target (obs.c). */
void obs_sincos(float x, float *s, float *c);

/* Indices (ascending) of the nearest min(n, POLICY_K_MAX) neighbours, ties to the lower index,
 * as trainer.contract.keep_nearest; returns how many.  Non-finite positions are never kept. */
int obs_keep_nearest(const obs_nbr_t *nbr, int n, uint8_t keep[POLICY_K_MAX]);

/* Node features.  prev_action is clipped to [-1, 1]; target is own slot's point in the body frame
 * (placement.h), metres. */
void obs_node(const float vel_body[2], const float prev_action[2], const float z[PROTO_LATENT_DIM],
              const float target[2], const obs_nbr_t *nbr, const uint8_t *keep, int k,
              float node[POLICY_NODE_DIM]);

/* One edge row e (POLICY_EDGE_DIM) for sensed neighbour n whose layer-0 message is m; own_q is the
 * point of own slot, and the desired distance is |own_q - m->q|.  Returns 1 (the row's mask), or 0
 * with e untouched when the sender's slot is not in the team.  msg_age is left to obs_set_age. */
int obs_edge(const float vel_body[2], const obs_nbr_t *n, const obs_msg0_t *m, const float own_q[2],
             int team_size, float *e);

/* One row's msg_age: age ticks / POLICY_EDGE_MSG_AGE_SCALE if mask, else 0 (trainer.contract.with_age). */
float obs_age(uint8_t age, uint8_t mask);

/* Every row's msg_age (obs_age); the other features are untouched. */
void obs_set_age(float edge[POLICY_K_MAX * POLICY_EDGE_DIM], const uint8_t age[POLICY_K_MAX],
                 const uint8_t mask[POLICY_K_MAX]);

/* Edge rows r < k for neighbour nbr[keep[r]] with message msg[r] (have[r] = 1 if it arrived),
 * every message fresh (msg_age 0).  A row without a message, or whose sender's slot is not in the
 * team, and every row from k on, is zero with mask 0. */
void obs_edges(const float vel_body[2], const obs_nbr_t *nbr, const uint8_t *keep, int k,
               const obs_msg0_t *msg, const uint8_t *have, const float own_q[2], int team_size,
               float edge[POLICY_K_MAX * POLICY_EDGE_DIM], uint8_t mask[POLICY_K_MAX]);

/* int16 fixed point for the int8 scheme: round(x * 2^frac), saturated to +-32767. */
void obs_quantize(const float *x, int n, int frac, int16_t *q);

/* The same for edge features, which the int8 scheme keeps as int32 of EDGE_BITS = 19 bits
 * (export/quantize.py): round(x 2^frac) clipped to +-OBS_EDGE_QMAX, NaN to 0. */
#define OBS_EDGE_QMAX 262143 /* 2^18 - 1 */
void obs_quantize_edge(const float *x, int n, int frac, int32_t *q);

#endif /* OBS_H */
