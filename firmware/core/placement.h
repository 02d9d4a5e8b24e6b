/*
 * placement.h - the shape's placement the team agrees on, and the slot swaps, on one board
 * (trainer/placement.py is the batched form, and the one the tests hold this to).
 *
 * A board keeps where it believes the shape sits: origin c and x-axis o (a unit vector) in its own
 * body frame, starting as "on me, along my heading".  Each tick, before the policy's stage a:
 *   1. odometry: c and o move by the turn it commanded and the displacement it measured;
 *   2. consensus: c and o are averaged with each kept neighbour's copy (its layer-0 message),
 *      brought into this board's body frame by the pose it sensed at the tick that copy was sent, then
 *      by its own motion since (a copy paired with today's pose drags the estimate along);
 *   3. the swap handshake: settle a pending swap (a copy of the partner holding this board's old
 *      slot confirms it; an unconfirmed copy without it, once the partner has had every copy of
 *      the proposal, reverts it; so does a window that closes unconfirmed), take a swap both sides
 *      proposed in the same tick, and propose the neighbour whose slot would bring both nearest
 *      their points (gain 2 p_j . R(o)(q_i - q_j) > POLICY_SWAP_MARGIN);
 *   4. target = c + R(o) q: own slot's point in the body frame, the policy's target feature.
 * Trades (commit, propose) read only copies of the shape this board holds (their `shape` epoch is
 * its own): across a formation switch a copy's point is the old shape's.  A blocked board (its
 * safety layer changed its command POLICY_SWAP_BLOCKED_TICKS ticks running while its point is
 * POLICY_SWAP_BLOCKED_FAR or farther: robots it may not pass stand between) says so in its message,
 * and a proposal to or from it needs only a gain above POLICY_SWAP_BLOCKED_MARGIN (below zero): the
 * neighbour in front takes the point, the blocked board the neighbour's.
 * Only own odometry, sensing and what neighbours sent are used.  Copies count from 1 to
 * POLICY_A_MAX + 1 ticks old (the newest held before this tick's exchange); a board keeps its own
 * past PLACEMENT_HIST ticks (the kept neighbours' poses, its motion since, what it sent) to pair them:
 * a copy from a neighbour it did not keep at the copy's tick is not averaged in.
 *
 * RAM: sizeof(placement_t) is 1,192 B on the RP2040 at POLICY_A_MAX 3 and K_MAX 16 (5 past ticks of
 * the 16 kept neighbours' poses; arm-none-eabi-nm -S of a sizeof probe, as board.h); nothing in it
 * depends on the team size.
 */
#ifndef PLACEMENT_H
#define PLACEMENT_H

#include <stdint.h>

#include "obs.h"

#define PLACEMENT_HIST (POLICY_A_MAX + 2)
#define PLACEMENT_NONE 0xFFu
#define PLACEMENT_COPIES_MAX 48 /* copies one tick reads at most (a board's message cache) */

/* One past tick of this board: its label, the neighbours it kept (their sensed poses), its own
 * motion since (a point then is R(turn) x + shift now) and what it sent (its slot and proposal). */
typedef struct {
    uint32_t tick;
    float turn, shift[2];
    float pose[POLICY_K_MAX][3]; /* rel_pos x, y, rel_heading */
    uint8_t id[POLICY_K_MAX];
    uint8_t n;
    uint8_t slot, prop;
    uint8_t valid;
} placement_past_t;

typedef struct {
    float c[2], o[2]; /* the shape's origin and x-axis, body frame */
    float q[2];       /* the point of the slot held */
    float pend_q[2];  /* the point of the slot held before a pending swap */
    uint32_t pend_t;  /* the tick both proposals of a pending swap were sent */
    uint32_t swaps, reverts;
    uint8_t id;       /* own robot id (the EPISODE's slot) */
    uint8_t slot;     /* the slot held now */
    uint8_t prop;     /* the robot proposed to in the last message, PLACEMENT_NONE */
    uint8_t pend;     /* the partner of a pending swap, PLACEMENT_NONE */
    uint8_t pend_old; /* the slot held before it */
    uint8_t confirmed;
    uint8_t started;
    uint8_t epoch;    /* the shape held (shape.h): 0 the EPISODE's, one more per switch */
    uint8_t changed;  /* in: ticks running the safety layer changed this board's command (board.c) */
    uint8_t far;      /* the last tick's target was POLICY_SWAP_BLOCKED_FAR or farther */
    uint8_t blocked;  /* this tick: changed >= POLICY_SWAP_BLOCKED_TICKS and far (sent in layer 0) */
    placement_past_t past[PLACEMENT_HIST]; /* [0]: this tick */
} placement_t;

/* A neighbour's newest layer-0 copy, as the placement reads it. */
typedef struct {
    uint32_t tick; /* the sender's tick */
    float q[2];
    float placement[4]; /* c x, y, o cos, sin in the sender's body frame */
    uint8_t id, slot, prop;
    uint8_t shape;   /* the epoch of the shape the sender held */
    uint8_t blocked; /* the sender was blocked when it sent it */
} placement_copy_t;

void placement_init(placement_t *f, uint8_t id, uint8_t slot, const float q[2]);

/* One tick at label t, before stage a: nbr[0..n) as sensed (keep[0..k) the kept ones), copies of
 * the neighbours heard; writes own target (metres, body frame).  held[1] is the turn command the
 * motors held over the period since the last tick (in lockstep the last ACTION; on a free-running
 * board the last two blended by how long each held: board.h), the turn the odometry counts, and
 * span that period's length in world steps (1 in lockstep; a free-running board's own clock). */
void placement_tick(placement_t *f, uint32_t t, const float vel_body[2], const float held[2], float span,
                const obs_nbr_t *nbr, int n, const uint8_t *keep, int k, const placement_copy_t *copies,
                int n_copies, float target[2]);

/* A formation switch (shape.h), before this tick's placement_tick: the shape `epoch` with points pt[slot]
 * (SHAPE_MAX rows): own point from it, and a pending swap's old slot's.  From now on a swap is
 * judged only on copies of this shape (their point is this shape's); settling a pending swap reads
 * slots only, so it goes on across the switch. */
void placement_switch(placement_t *f, uint8_t epoch, const float (*pt)[2]);

/* What this tick's layer-0 message carries: the placement estimate and the proposal (PLACEMENT_NONE while
 * a swap is pending). */
void placement_message(const placement_t *f, float placement[4], uint8_t *prop);

#endif /* PLACEMENT_H */
