/*
 * obs.c - the observation contract in C.  Every formula mirrors trainer/contract.py line for
 * line (the comment names the feature); the tests hold it to build_node / build_edges.
 */
#include "obs.h"

#include <math.h>
#include <string.h>

/* The model's z features are the latent code the wire carries (PROTO_LATENT_DIM numbers): a model
 * built for another size must not compile against this firmware. */
typedef char obs_require_latent_dim[POLICY_NODE_Z_SIZE == PROTO_LATENT_DIM &&
                                    POLICY_EDGE_Z_SRC_SIZE == PROTO_LATENT_DIM ? 1 : -1];
/* obs_set_age writes one msg_age number per row (contract v2's last edge feature). */
typedef char obs_require_one_age[POLICY_EDGE_MSG_AGE_SIZE == 1 ? 1 : -1];

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

static float norm2(const float v[2]) { return sqrtf(v[0] * v[0] + v[1] * v[1]); }

/* obs_sincos: sin and cos of a heading difference from + - * only, in a fixed order.  libm's sinf/cosf differ
 * in the last bits between glibc, newlib and the RP2040 SDK's boot-ROM float code; the int8
 * scheme's 19-bit edge features resolve such differences, and a native board and an emulated
 * RP2040 fed the same frames must compute the same action (tests/test_rp2040_emulated.py).  IEEE
 * + - * and sqrt are correctly rounded on every target, so these are the same bits everywhere
 * (builds must not contract a * b + c into a fused multiply-add: firmware flags, -ffp-contract=off).
 * Range reduction by quadrant with pi/2 in two parts (|x| <= 4 pi: headings are differences of two
 * angles in [-pi, pi]), then Taylor polynomials on [-pi/4, pi/4]; error about 2e-7 against sin
 * and cos in double, what the float32 contract computes to within its own rounding. */
void obs_sincos(float x, float *s, float *c)
{
    const float k = (float)(int32_t)(x * 0.636619772f + (x >= 0.0f ? 0.5f : -0.5f)); /* x / (pi/2) */
    const float r = (x - k * 1.57079625f) - k * 7.54978995e-8f; /* pi/2 = 1.57079625 + 7.5498e-8 */
    const float r2 = r * r;
    const float sr = r + r * r2 * (-1.66666672e-1f + r2 * (8.33333377e-3f + r2 * (-1.98412698e-4f
                                                                                 + r2 * 2.75573188e-6f)));
    const float cr = 1.0f + r2 * (-0.5f + r2 * (4.16666679e-2f + r2 * (-1.38888892e-3f + r2 * 2.48015876e-5f)));
    switch ((int32_t)k & 3) {
    case 0: *s = sr; *c = cr; break;
    case 1: *s = cr; *c = -sr; break;
    case 2: *s = -sr; *c = -cr; break;
    default: *s = -cr; *c = sr; break;
    }
}

int obs_keep_nearest(const obs_nbr_t *nbr, int n, uint8_t keep[POLICY_K_MAX])
{
    /* insertion into a list sorted by (distance, index), at most K_MAX long */
    float best_d[POLICY_K_MAX];
    uint8_t best_i[POLICY_K_MAX];
    int k = 0, i, j, a, b;
    for (i = 0; i < n; ++i) {
        float d = norm2(nbr[i].rel_pos);
        if (!(d < INFINITY)) { /* NaN or inf: a broken sensor reading is not a neighbour */
            continue;
        }
        if (k == POLICY_K_MAX && !(d < best_d[k - 1])) {
            continue;
        }
        j = k < POLICY_K_MAX ? k++ : k - 1;
        while (j > 0 && d < best_d[j - 1]) { /* strict: an equal distance keeps the lower index first */
            best_d[j] = best_d[j - 1];
            best_i[j] = best_i[j - 1];
            --j;
        }
        best_d[j] = d;
        best_i[j] = (uint8_t)i;
    }
    /* ascending index order: rows follow the sensed order, as the contract's mask does */
    for (a = 0; a < k; ++a) {
        keep[a] = best_i[a];
    }
    for (a = 1; a < k; ++a) {
        uint8_t v = keep[a];
        for (b = a; b > 0 && keep[b - 1] > v; --b) {
            keep[b] = keep[b - 1];
        }
        keep[b] = v;
    }
    return k;
}

void obs_node(const float vel_body[2], const float prev_action[2], const float z[PROTO_LATENT_DIM],
              const float target[2], const obs_nbr_t *nbr, const uint8_t *keep, int k,
              float node[POLICY_NODE_DIM])
{
    const float near = POLICY_WORLD_NEAR_DIST, c = POLICY_WORLD_CONTACT_DIST;
    float nn = POLICY_WORLD_R_COMM, risk_near = 0.0f, risk_front = 0.0f, u0, u1, speed, far, shrink;
    int r;
    for (r = 0; r < k; ++r) {
        const obs_nbr_t *n = &nbr[keep[r]];
        float d = norm2(n->rel_pos);
        nn = d < nn ? d : nn; /* nn_dist: nearest, r_comm when alone (and capped there) */
        if (d < near) {
            risk_near += 1.0f;
        }
        if (n->rel_pos[0] > 0.0f) { /* risk_front: ahead only */
            float f = clampf((near - d) / (0.5f * c), 0.0f, 1.0f);
            risk_front = f > risk_front ? f : risk_front;
        }
    }
    risk_near = risk_near > POLICY_WORLD_RISK_NEAR_CAP ? POLICY_WORLD_RISK_NEAR_CAP : risk_near;
    u0 = clampf(prev_action[0], -1.0f, 1.0f);
    u1 = clampf(prev_action[1], -1.0f, 1.0f);
    speed = norm2(vel_body);

    memset(node, 0, sizeof(float) * POLICY_NODE_DIM);
    node[POLICY_NODE_VEL_BODY_OFFSET] = vel_body[0] / POLICY_NODE_VEL_BODY_SCALE;
    node[POLICY_NODE_VEL_BODY_OFFSET + 1] = vel_body[1] / POLICY_NODE_VEL_BODY_SCALE;
    node[POLICY_NODE_NN_DIST_OFFSET] = nn / POLICY_NODE_NN_DIST_SCALE;
    node[POLICY_NODE_RISK_NEAR_OFFSET] = risk_near / POLICY_NODE_RISK_NEAR_SCALE;
    node[POLICY_NODE_RISK_FRONT_OFFSET] = risk_front / POLICY_NODE_RISK_FRONT_SCALE;
    node[POLICY_NODE_STUCK_OFFSET] =
        clampf(fabsf(u0) - speed / POLICY_WORLD_V_MAX, 0.0f, 1.0f) / POLICY_NODE_STUCK_SCALE;
    node[POLICY_NODE_PREV_ACTION_OFFSET] = u0 / POLICY_NODE_PREV_ACTION_SCALE;
    node[POLICY_NODE_PREV_ACTION_OFFSET + 1] = u1 / POLICY_NODE_PREV_ACTION_SCALE;
    node[POLICY_NODE_DEGREE_OFFSET] = (float)k / POLICY_NODE_DEGREE_SCALE;
    for (r = 0; r < POLICY_NODE_Z_SIZE; ++r) {
        node[POLICY_NODE_Z_OFFSET + r] = z[r] / POLICY_NODE_Z_SCALE;
    }
    /* target: clipped to POLICY_TARGET_CLIP (contract.clip_target); target_far: its length, to r_comm */
    far = norm2(target);
    shrink = POLICY_TARGET_CLIP / (far > POLICY_TARGET_CLIP ? far : POLICY_TARGET_CLIP);
    node[POLICY_NODE_TARGET_OFFSET] = target[0] * shrink / POLICY_NODE_TARGET_SCALE;
    node[POLICY_NODE_TARGET_OFFSET + 1] = target[1] * shrink / POLICY_NODE_TARGET_SCALE;
    node[POLICY_NODE_TARGET_FAR_OFFSET] =
        (far < POLICY_WORLD_R_COMM ? far : POLICY_WORLD_R_COMM) / POLICY_NODE_TARGET_FAR_SCALE;
}

int obs_edge(const float vel_body[2], const obs_nbr_t *n, const obs_msg0_t *m, const float own_q[2],
             int team_size, float *e)
{
    float px = n->rel_pos[0], py = n->rel_pos[1], dist, safe, ch, sh, d_des, err, w, vjx, vjy, dqx, dqy;
    int q;
    if (m->slot >= team_size) { /* no desired distance to it: not a member of this formation */
        return 0;
    }
    dist = sqrtf(px * px + py * py);
    safe = dist > 1e-9f ? dist : 1e-9f;
    obs_sincos(n->rel_heading, &sh, &ch);
    dqx = m->q[0] - own_q[0];
    dqy = m->q[1] - own_q[1];
    d_des = sqrtf(dqx * dqx + dqy * dqy); /* D[rho_j, rho_i] from the two slots' points */
    err = dist - d_des;
    w = POLICY_WORLD_D / (d_des > POLICY_WORLD_D ? d_des : POLICY_WORLD_D);
    w = w * w;
    /* rel_vel: the sender's body-frame velocity rotated into i's frame, minus own */
    vjx = ch * m->v_body[0] - sh * m->v_body[1];
    vjy = sh * m->v_body[0] + ch * m->v_body[1];
    e[POLICY_EDGE_REL_POS_OFFSET] = px / POLICY_EDGE_REL_POS_SCALE;
    e[POLICY_EDGE_REL_POS_OFFSET + 1] = py / POLICY_EDGE_REL_POS_SCALE;
    e[POLICY_EDGE_DIST_OFFSET] = dist / POLICY_EDGE_DIST_SCALE;
    e[POLICY_EDGE_BEARING_OFFSET] = (py / safe) / POLICY_EDGE_BEARING_SCALE;     /* sin */
    e[POLICY_EDGE_BEARING_OFFSET + 1] = (px / safe) / POLICY_EDGE_BEARING_SCALE; /* cos */
    e[POLICY_EDGE_REL_HEADING_OFFSET] = sh / POLICY_EDGE_REL_HEADING_SCALE;
    e[POLICY_EDGE_REL_HEADING_OFFSET + 1] = ch / POLICY_EDGE_REL_HEADING_SCALE;
    e[POLICY_EDGE_REL_VEL_OFFSET] = (vjx - vel_body[0]) / POLICY_EDGE_REL_VEL_SCALE;
    e[POLICY_EDGE_REL_VEL_OFFSET + 1] = (vjy - vel_body[1]) / POLICY_EDGE_REL_VEL_SCALE;
    for (q = 0; q < POLICY_EDGE_Z_SRC_SIZE; ++q) {
        e[POLICY_EDGE_Z_SRC_OFFSET + q] = m->z[q] / POLICY_EDGE_Z_SRC_SCALE;
    }
    e[POLICY_EDGE_D_DES_OFFSET] = d_des / POLICY_EDGE_D_DES_SCALE;
    e[POLICY_EDGE_DIST_ERR_OFFSET] = err / POLICY_EDGE_DIST_ERR_SCALE;
    e[POLICY_EDGE_SPRING_OFFSET] = (err * px / safe) / POLICY_EDGE_SPRING_SCALE;
    e[POLICY_EDGE_SPRING_OFFSET + 1] = (err * py / safe) / POLICY_EDGE_SPRING_SCALE;
    e[POLICY_EDGE_SPRING_W_OFFSET] = (err * px / safe) * w / POLICY_EDGE_SPRING_W_SCALE;
    e[POLICY_EDGE_SPRING_W_OFFSET + 1] = (err * py / safe) * w / POLICY_EDGE_SPRING_W_SCALE;
    e[POLICY_EDGE_MSG_AGE_OFFSET] = 0.0f;
    return 1;
}

float obs_age(uint8_t age, uint8_t mask)
{
    /* as with_age: (age / A_MAX) * mask, in float, so a masked row's age is exactly 0 */
    return mask ? (float)age / POLICY_EDGE_MSG_AGE_SCALE : 0.0f;
}

void obs_set_age(float edge[POLICY_K_MAX * POLICY_EDGE_DIM], const uint8_t age[POLICY_K_MAX],
                 const uint8_t mask[POLICY_K_MAX])
{
    int r;
    for (r = 0; r < POLICY_K_MAX; ++r) {
        edge[r * POLICY_EDGE_DIM + POLICY_EDGE_MSG_AGE_OFFSET] = obs_age(age[r], mask[r]);
    }
}

void obs_edges(const float vel_body[2], const obs_nbr_t *nbr, const uint8_t *keep, int k,
               const obs_msg0_t *msg, const uint8_t *have, const float own_q[2], int team_size,
               float edge[POLICY_K_MAX * POLICY_EDGE_DIM], uint8_t mask[POLICY_K_MAX])
{
    int r;
    memset(edge, 0, sizeof(float) * POLICY_K_MAX * POLICY_EDGE_DIM);
    memset(mask, 0, POLICY_K_MAX);
    for (r = 0; r < k && r < POLICY_K_MAX; ++r) {
        if (have[r]) {
            mask[r] = (uint8_t)obs_edge(vel_body, &nbr[keep[r]], &msg[r], own_q, team_size,
                                        edge + r * POLICY_EDGE_DIM);
        }
    }
}

/* round(x 2^frac) to nearest, ties to even (lrintf's default mode, numpy's rint), saturated to
 * +-qmax, NaN to 0: the same integer as lrintf(clampf(x * ldexpf(1, frac), -qmax, qmax)), from the
 * float's bits.  Scaling by 2^frac only moves the exponent, so it is exact, and the rounding is
 * integer work: on the FPU-less RP2040 the float multiply, clamp and lrintf it replaces cost
 * about 110 cycles a feature, 35k of an 8-neighbour tick (bench/firmware.py --profile). */
static inline int32_t fixed_rne(float x, int frac, int32_t qmax)
{
    union {
        float f;
        uint32_t u;
    } v;
    uint32_t mant, q;
    int e, sh;
    v.f = x;
    if (!(v.u << 1)) {
        return 0; /* +-0: the padded and masked-out edge rows, half of them at 8 neighbours */
    }
    e = (int)((v.u >> 23) & 0xFFu);
    if (e == 0xFF) { /* inf saturates, NaN is 0: never a wild actuator */
        return (v.u & 0x7FFFFFu) ? 0 : ((v.u >> 31) ? -qmax : qmax);
    }
    mant = v.u & 0x7FFFFFu;
    if (e) {
        mant |= 0x800000u; /* |x| = mant 2^(e - 150) */
    } else {
        e = 1; /* subnormal: |x| = mant 2^-149 */
    }
    sh = e - 150 + frac; /* |x| 2^frac = mant 2^sh */
    if (sh >= 0) {
        q = sh > 7 ? (uint32_t)qmax + 1u : mant << sh; /* mant < 2^24: >= 2^31 only past sh 7 */
    } else if (sh < -24) {
        q = 0; /* below 2^-1: rounds to 0 */
    } else {
        const int s = -sh;
        const uint32_t rem = mant & ((1u << s) - 1u), half = 1u << (s - 1);
        q = mant >> s;
        q += rem > half || (rem == half && (q & 1u)); /* to nearest, ties to even */
    }
    if (q > (uint32_t)qmax) {
        q = (uint32_t)qmax;
    }
    return (v.u >> 31) ? -(int32_t)q : (int32_t)q;
}

void obs_quantize(const float *x, int n, int frac, int16_t *q)
{
    int i;
    for (i = 0; i < n; ++i) {
        q[i] = (int16_t)fixed_rne(x[i], frac, 32767);
    }
}

void obs_quantize_edge(const float *x, int n, int frac, int32_t *q)
{
    int i;
    for (i = 0; i < n; ++i) {
        q[i] = fixed_rne(x[i], frac, OBS_EDGE_QMAX);
    }
}
