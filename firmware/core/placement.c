/*
 * placement.c - the shape's placement and the slot swaps on one board (placement.h;
 * trainer/placement.py is the batched form, step for step).
 */
#include "placement.h"

#include <math.h>
#include <string.h>

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }

/* R(o) v for a unit vector o = (cos, sin) */
static void rot(const float o[2], const float v[2], float out[2])
{
    const float x = o[0] * v[0] - o[1] * v[1];
    const float y = o[1] * v[0] + o[0] * v[1];
    out[0] = x;
    out[1] = y;
}

static void unit_of(float angle, float u[2])
{
    obs_sincos(angle, &u[1], &u[0]);
}

void placement_init(placement_t *f, uint8_t id, uint8_t slot, const float q[2])
{
    memset(f, 0, sizeof *f);
    f->o[0] = 1.0f; /* the shape sits on me, along my heading */
    f->id = id;
    f->slot = slot;
    f->q[0] = q[0];
    f->q[1] = q[1];
    f->prop = f->pend = PLACEMENT_NONE;
}

static const placement_past_t *past_at(const placement_t *f, uint32_t tick)
{
    int h;
    for (h = 0; h < PLACEMENT_HIST; ++h) {
        if (f->past[h].valid && f->past[h].tick == tick) {
            return &f->past[h];
        }
    }
    return NULL;
}

static int find_id(const uint8_t *ids, int n, uint8_t id)
{
    int r;
    for (r = 0; r < n; ++r) {
        if (ids[r] == id) {
            return r;
        }
    }
    return -1;
}

/* Into this tick's body frame: turned by the commanded w held, moved by the measured v, over span
 * world steps; the past ticks' motion since grows by this step. */
static void odometry(placement_t *f, const float vel_body[2], const float held[2], float span)
{
    const float turn = clampf(held[1], -1.0f, 1.0f) * POLICY_WORLD_DTHETA_MAX * span;
    const float step[2] = {vel_body[0] * POLICY_WORLD_DT * span, vel_body[1] * POLICY_WORLD_DT * span};
    float back[2], v[2];
    int h;
    unit_of(-turn, back);
    rot(back, f->c, v);
    f->c[0] = v[0] - step[0];
    f->c[1] = v[1] - step[1];
    rot(back, f->o, v);
    f->o[0] = v[0];
    f->o[1] = v[1];
    memmove(&f->past[1], &f->past[0], sizeof(placement_past_t) * (PLACEMENT_HIST - 1));
    for (h = 1; h < PLACEMENT_HIST; ++h) {
        placement_past_t *p = &f->past[h];
        p->turn -= turn;
        rot(back, p->shift, v);
        p->shift[0] = v[0] - step[0];
        p->shift[1] = v[1] - step[1];
    }
}

/* Average own estimate with the usable copies, each brought in by the pose sensed when it was sent;
 * in the kept neighbours' order (order[]: copy index per kept row, -1 for none), so the sum does
 * not depend on the order the messages came in. */
static void consensus(placement_t *f, const placement_copy_t *copies, const uint8_t *usable, const int *order, int k)
{
    float c[2] = {f->c[0], f->c[1]}, o[2] = {f->o[0], f->o[1]}, count = 1.0f, norm;
    int row;
    for (row = 0; row < k; ++row) {
        const int m = order[row];
        const placement_copy_t *cp = m >= 0 ? &copies[m] : NULL;
        const placement_past_t *then;
        float rel[2], since[2], a[2], b[2];
        int r;
        if (!cp || !usable[m] || (then = past_at(f, cp->tick)) == NULL ||
            (r = find_id(then->id, then->n, cp->id)) < 0) {
            continue; /* out of range when it sent this copy: nothing to pair it with */
        }
        unit_of(then->pose[r][2], rel);
        rot(rel, &cp->placement[0], a);
        a[0] += then->pose[r][0];
        a[1] += then->pose[r][1];
        unit_of(then->turn, since);
        rot(since, a, b);
        c[0] += b[0] + then->shift[0];
        c[1] += b[1] + then->shift[1];
        rot(rel, &cp->placement[2], a);
        rot(since, a, b);
        o[0] += b[0];
        o[1] += b[1];
        count += 1.0f;
    }
    f->c[0] = c[0] / count;
    f->c[1] = c[1] / count;
    norm = sqrtf(o[0] * o[0] + o[1] * o[1]);
    norm = norm > 1e-12f ? norm : 1e-12f;
    f->o[0] = o[0] / norm;
    f->o[1] = o[1] / norm;
}

static void settle(placement_t *f, uint32_t t, const placement_copy_t *copies, const uint8_t *heard, int n_copies)
{
    const uint32_t decided = f->pend_t + POLICY_SWAP_DECIDED;
    int m, revert = 0, done;
    if (f->pend == PLACEMENT_NONE) {
        return;
    }
    for (m = 0; m < n_copies; ++m) {
        const placement_copy_t *cp = &copies[m];
        if (!heard[m] || cp->id != f->pend) {
            continue;
        }
        if (cp->tick > f->pend_t && cp->slot == f->pend_old) {
            f->confirmed = 1;
        }
        revert = !f->confirmed && cp->tick >= decided && cp->tick < decided + POLICY_SWAP_PENDING_TICKS &&
                 cp->slot != f->pend_old;
    }
    done = t >= decided + POLICY_SWAP_PENDING_TICKS;
    revert = revert || (done && !f->confirmed); /* a window closed unconfirmed: the partner never came */
    if (revert) {
        f->slot = f->pend_old;
        f->q[0] = f->pend_q[0];
        f->q[1] = f->pend_q[1];
        ++f->reverts;
    }
    if (revert || done) {
        f->pend = PLACEMENT_NONE;
    }
}

static void commit(placement_t *f, const placement_copy_t *copies, const uint8_t *heard, int n_copies)
{
    const placement_copy_t *take = NULL;
    int m;
    if (f->pend != PLACEMENT_NONE) {
        return;
    }
    for (m = 0; m < n_copies; ++m) {
        const placement_copy_t *cp = &copies[m];
        const placement_past_t *then;
        if (!heard[m] || cp->prop != f->id || cp->shape != f->epoch || (then = past_at(f, cp->tick)) == NULL) {
            continue;
        }
        /* both proposed each other in the same tick, and this board still holds the slot it had then */
        if (then->prop == cp->id && then->slot == f->slot && (take == NULL || cp->id < take->id)) {
            take = cp;
        }
    }
    if (take == NULL) {
        return;
    }
    f->pend_old = f->slot;
    f->pend_q[0] = f->q[0];
    f->pend_q[1] = f->q[1];
    f->slot = take->slot;
    f->q[0] = take->q[0];
    f->q[1] = take->q[1];
    f->pend_t = take->tick;
    f->confirmed = 0;
    f->pend = take->id;
    ++f->swaps;
}

static void propose(placement_t *f, const obs_nbr_t *nbr, const uint8_t *keep, const placement_copy_t *copies,
                    const uint8_t *usable, const int *order, int k)
{
    float best = -1.0f; /* the largest gain above its pair's margin */
    uint8_t who = PLACEMENT_NONE;
    int row;
    f->prop = PLACEMENT_NONE;
    if (f->pend != PLACEMENT_NONE) {
        return;
    }
    for (row = 0; row < k; ++row) { /* kept order: a tie goes the same way whatever came in first */
        const int m = order[row], r = keep[row];
        const placement_copy_t *cp = m >= 0 ? &copies[m] : NULL;
        float dq[2], d[2], gain;
        if (!cp || !usable[m] || cp->slot == f->slot || cp->shape != f->epoch) {
            continue;
        }
        dq[0] = f->q[0] - cp->q[0];
        dq[1] = f->q[1] - cp->q[1];
        rot(f->o, dq, d);
        gain = 2.0f * (nbr[r].rel_pos[0] * d[0] + nbr[r].rel_pos[1] * d[1]);
        gain -= (f->blocked || cp->blocked) ? POLICY_SWAP_BLOCKED_MARGIN : POLICY_SWAP_MARGIN;
        if (gain > best) {
            best = gain;
            who = cp->id;
        }
    }
    if (best > 0.0f) {
        f->prop = who;
    }
}

void placement_tick(placement_t *f, uint32_t t, const float vel_body[2], const float held[2], float span,
                const obs_nbr_t *nbr, int n, const uint8_t *keep, int k, const placement_copy_t *copies,
                int n_copies, float target[2])
{
    uint8_t heard[PLACEMENT_COPIES_MAX], usable[PLACEMENT_COPIES_MAX];
    int order[PROTO_SENSE_MAX_NBR];
    placement_past_t *now;
    int m, r;
    if (n_copies > PLACEMENT_COPIES_MAX) {
        n_copies = PLACEMENT_COPIES_MAX;
    }
    if (f->started) {
        odometry(f, vel_body, held, span);
    }
    f->started = 1;
    now = &f->past[0];
    memset(now, 0, sizeof *now);
    now->tick = t;
    now->valid = 1;
    now->n = (uint8_t)k;
    for (r = 0; r < k; ++r) {
        const obs_nbr_t *s = &nbr[keep[r]];
        now->id[r] = s->id;
        now->pose[r][0] = s->rel_pos[0];
        now->pose[r][1] = s->rel_pos[1];
        now->pose[r][2] = s->rel_heading;
    }
    /* heard: sensed now, with a copy 1..A_MAX + 1 ticks old; usable: heard and kept */
    for (r = 0; r < k; ++r) {
        order[r] = -1;
    }
    for (m = 0; m < n_copies; ++m) {
        const uint32_t age = t - copies[m].tick;
        int sensed = -1;
        for (r = 0; r < n && sensed < 0; ++r) {
            sensed = nbr[r].id == copies[m].id ? r : -1;
        }
        heard[m] = (uint8_t)(sensed >= 0 && copies[m].tick < t && age <= POLICY_A_MAX + 1u);
        usable[m] = 0;
        for (r = 0; heard[m] && r < k; ++r) {
            if (nbr[keep[r]].id == copies[m].id) {
                usable[m] = 1;
                order[r] = m;
            }
        }
    }
    f->blocked = (uint8_t)(f->far && f->changed >= POLICY_SWAP_BLOCKED_TICKS);
    consensus(f, copies, usable, order, k);
    settle(f, t, copies, heard, n_copies);
    commit(f, copies, heard, n_copies);
    propose(f, nbr, keep, copies, usable, order, k);
    now->slot = f->slot;
    now->prop = f->pend != PLACEMENT_NONE ? PLACEMENT_NONE : f->prop;
    rot(f->o, f->q, target);
    target[0] += f->c[0];
    target[1] += f->c[1];
    f->far = (uint8_t)(target[0] * target[0] + target[1] * target[1] >=
                       POLICY_SWAP_BLOCKED_FAR * POLICY_SWAP_BLOCKED_FAR);
}

void placement_switch(placement_t *f, uint8_t epoch, const float (*pt)[2])
{
    f->epoch = epoch;
    f->q[0] = pt[f->slot][0];
    f->q[1] = pt[f->slot][1];
    if (f->pend != PLACEMENT_NONE) {
        f->pend_q[0] = pt[f->pend_old][0];
        f->pend_q[1] = pt[f->pend_old][1];
    }
}

void placement_message(const placement_t *f, float placement[4], uint8_t *prop)
{
    placement[0] = f->c[0];
    placement[1] = f->c[1];
    placement[2] = f->o[0];
    placement[3] = f->o[1];
    *prop = f->pend != PLACEMENT_NONE ? PLACEMENT_NONE : f->prop;
}
