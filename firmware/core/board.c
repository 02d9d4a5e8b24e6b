/*
 * board.c - the control-tick state machine (board.h).  The order of work inside a tick is
 * trainer/actor.py's: node features -> stage a -> exchange m0 -> edges -> stage b -> exchange
 * m1 -> stage c.  The one implementation of it: every runtime backend runs this file (native
 * stages, or stages the host supplies), and no line here depends on the quantization scheme;
 * policy.h's door converts features, actions and messages.
 */
#include "board.h"

#include <string.h>

#define H POLICY_HIDDEN
#define K POLICY_K_MAX
#define HAVE(layer) (1u << (layer)) /* board_entry_t.have's bit for a layer */

/* Both layers' messages are H long (one row-pointer array serves both), and every kept neighbour can have an entry. */
typedef char board_require_sizes[POLICY_MSG0_LEN == H && POLICY_MSG1_LEN == H && BOARD_CACHE > K ? 1 : -1];

/* The wire bytes of a frame of `payload` bytes at most (COBS adds one per 254, then the 0x00). */
#define WIRE_OF(payload) ((PROTO_HEADER_LEN + (payload) + PROTO_CRC_LEN) * 255 / 254 + 2)
/* on_sense's most: a SHAPE relay, m0, m1 and the ACTION (a board alone finishes its tick at once) */
typedef char board_out_fits[WIRE_OF(PROTO_SHAPE_MAX_LEN) + 2 * WIRE_OF(PROTO_NEIGHBOUR_MSG_MAX_LEN) +
                                        WIRE_OF(PROTO_ACTION_FIXED_LEN) <= BOARD_OUT_MAX ? 1 : -1];

void board_init(board_t *b, uint32_t board_id, uint32_t layer_timeout_ms)
{
    memset(b, 0, sizeof *b);
    b->phase = BOARD_NO_EPISODE;
    b->board_id = board_id;
    b->layer_timeout_ms = layer_timeout_ms;
}

static size_t emit(const proto_frame_t *f, uint8_t *out, size_t cap)
{
    proto_status_t st;
    size_t n = 0;
    return proto_encode(f, out, cap, &n, &st) == PROTO_E_OK ? n : 0;
}

static int hex_digit(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    return (c >= 'a' && c <= 'f') ? c - 'a' + 10 : 0;
}

size_t board_hello(const board_t *b, uint8_t *out, size_t cap)
{
    proto_frame_t f;
    int i;
    memset(&f, 0, sizeof f);
    f.type = PROTO_T_HELLO;
    f.u.hello.board_id = b->board_id;
    f.u.hello.fw_version = BOARD_FW_VERSION;
    f.u.hello.contract_version = POLICY_CONTRACT_VERSION;
    for (i = 0; i < PROTO_MODEL_HASH_BYTES; ++i) {
        f.u.hello.model_hash[i] =
            (uint8_t)(hex_digit(policy_model_hash[2 * i]) << 4 | hex_digit(policy_model_hash[2 * i + 1]));
    }
    return emit(&f, out, cap);
}

static size_t error(board_t *b, int code, int about, unsigned field, uint8_t *out, size_t cap)
{
    proto_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = PROTO_T_ERROR;
    f.u.error.code = (uint8_t)code;
    f.u.error.about = (uint8_t)about;
    f.u.error.detail = (uint16_t)field;
    f.u.error.count = ++b->errors;
    return emit(&f, out, cap);
}

/* Own layer message as a NEIGHBOUR_MSG frame. */
static size_t send_msg(board_t *b, int layer, const policy_msg_t *m, uint8_t *out, size_t cap)
{
    proto_frame_t f;
    proto_msg_t msg;
    proto_status_t st;
    memset(&msg, 0, sizeof msg);
    policy_msg_out(layer, m, &msg);
    memcpy(msg.z, b->episode.z, sizeof msg.z);
    memcpy(msg.v_body, b->vel_body, sizeof msg.v_body);
    msg.slot = b->placement.slot;
    msg.shape = b->placement.epoch;
    msg.blocked = b->placement.blocked;
    memcpy(msg.q, b->placement.q, sizeof msg.q);
    placement_message(&b->placement, msg.placement, &msg.prop);
    f.type = PROTO_T_NEIGHBOUR_MSG;
    f.u.nbr_msg.tick = b->tick;
    f.u.nbr_msg.layer = (uint8_t)layer;
    f.u.nbr_msg.sender = b->episode.id;
    f.u.nbr_msg.payload_len =
        (uint8_t)proto_msg_encode(layer, &msg, f.u.nbr_msg.payload, sizeof f.u.nbr_msg.payload, &st);
    return emit(&f, out, cap);
}

/* ---- the message cache (board.h) ---------------------------------------------------------- */
static board_entry_t *find(board_t *b, unsigned sender)
{
    int i;
    for (i = 0; i < BOARD_CACHE; ++i) {
        if (b->mem.cache[i].have && b->mem.cache[i].sender == sender) {
            return &b->mem.cache[i];
        }
    }
    return NULL;
}

static uint32_t newest(const board_entry_t *e)
{
    if (!(e->have & HAVE(1))) {
        return e->tick[0];
    }
    if (!(e->have & HAVE(0))) {
        return e->tick[1];
    }
    return e->tick[0] > e->tick[1] ? e->tick[0] : e->tick[1];
}

static int is_kept(const board_t *b, unsigned sender)
{
    int r;
    for (r = 0; r < b->k; ++r) {
        if (b->nbr[b->keep[r]].id == sender) {
            return 1;
        }
    }
    return 0;
}

/* Where a new sender goes: a free entry, else, among the senders this board did not keep at its
 * last SENSE, the one whose newest message is oldest (ties to the lowest sender id, so the choice
 * depends on what was heard, not on where it was stored).  BOARD_CACHE > POLICY_K_MAX, so there is
 * always such an entry: a kept neighbour's messages are never evicted. */
static board_entry_t *victim(board_t *b)
{
    board_entry_t *v = NULL;
    int i;
    for (i = 0; i < BOARD_CACHE; ++i) {
        board_entry_t *e = &b->mem.cache[i];
        if (!e->have) {
            return e;
        }
        if (is_kept(b, e->sender)) {
            continue;
        }
        if (!v || newest(e) < newest(v) || (newest(e) == newest(v) && e->sender < v->sender)) {
            v = e;
        }
    }
    return v;
}

/* Ticks between a message and label t; 0 for a sender whose clock runs ahead of this board's. */
static uint32_t age(uint32_t t, uint32_t sent) { return sent > t ? 0 : t - sent; }

/* Whether a layer message of sender tick `tick` replaces what e holds: nothing of that layer yet,
 * newer, or the cached one expired (a sender that restarted its clock counts again). */
static int takes(const board_t *b, const board_entry_t *e, int layer, uint32_t tick)
{
    if (!e || !(e->have & HAVE(layer))) {
        return 1;
    }
    return tick > e->tick[layer] || age(b->tick, e->tick[layer]) > POLICY_A_MAX;
}

static void store(board_t *b, board_entry_t *e, const proto_nbr_msg_t *m, const proto_msg_t *msg,
                  const policy_msg_t *v)
{
    int layer = m->layer;
    if (!e) {
        e = victim(b);
        memset(e, 0, sizeof *e); /* nothing of an evicted sender may pass for the new one's */
        e->sender = m->sender;
        e->fc[0].tick = e->fc[1].tick = UINT32_MAX; /* no placement copy yet: never before a tick */
    }
    memcpy(e->m[layer], v, sizeof e->m[layer]);
    e->tick[layer] = m->tick;
    e->have |= HAVE(layer);
    if (layer == 0) {
        memcpy(e->msg0.z, msg->z, sizeof e->msg0.z);
        memcpy(e->msg0.v_body, msg->v_body, sizeof e->msg0.v_body);
        e->msg0.slot = msg->slot;
        memcpy(e->msg0.q, msg->q, sizeof e->msg0.q);
        e->fc[1] = e->fc[0];
        e->fc[0].tick = m->tick;
        e->fc[0].id = m->sender;
        e->fc[0].slot = msg->slot;
        e->fc[0].prop = msg->prop;
        e->fc[0].shape = msg->shape;
        e->fc[0].blocked = msg->blocked;
        memcpy(e->fc[0].q, msg->q, sizeof e->fc[0].q);
        memcpy(e->fc[0].placement, msg->placement, sizeof e->fc[0].placement);
    }
    b->heard_max = m->tick > b->heard_max ? m->tick : b->heard_max; /* the next label catches up */
}

/* Kept neighbour r's cached layer message if it is at most A_MAX old (its age into *a), else NULL. */
static const board_entry_t *usable(board_t *b, int r, int layer, uint8_t *a)
{
    const board_entry_t *e = find(b, b->nbr[b->keep[r]].id);
    uint32_t n;
    *a = 0;
    if (!e || !(e->have & HAVE(layer))) {
        return NULL;
    }
    n = age(b->tick, e->tick[layer]);
    if (n > POLICY_A_MAX) {
        return NULL;
    }
    *a = (uint8_t)n;
    return e;
}

/* Whether a layer can go on before its deadline: every neighbour it would use (layer 0: the kept
 * ones; layer 1: those in layer 0) has a message of this tick or later. */
static int layer_in(board_t *b, int layer)
{
    int r;
    for (r = 0; r < b->k; ++r) {
        const board_entry_t *e;
        if (layer == 1 && !b->mask[r]) {
            continue;
        }
        e = find(b, b->nbr[b->keep[r]].id);
        if (!e || !(e->have & HAVE(layer)) || e->tick[layer] < b->tick) {
            return 0;
        }
    }
    return 1;
}

/* ---- the stages ----------------------------------------------------------------------------- */
/* Stage b's inputs from the cache: edge rows (built in float, one row at a time, then in the
 * policy's form), mask, msg_age (layer 0's) and m0's rows (pointers into the cache). */
static void gather0(board_t *b)
{
    int r;
    memset(b->mask, 0, sizeof b->mask);
    for (r = 0; r < K; ++r) {
        float row[POLICY_EDGE_DIM];
        uint8_t a = 0;
        const board_entry_t *e = r < b->k ? usable(b, r, 0, &a) : NULL;
        memset(row, 0, sizeof row);
        if (e && obs_edge(b->vel_body, &b->nbr[b->keep[r]], &e->msg0, b->placement.q,
                          b->episode.team_size, row)) {
            b->mask[r] = 1;
            b->m_nbr[r] = e->m[0];
        }
        row[POLICY_EDGE_MSG_AGE_OFFSET] = obs_age(a, b->mask[r]);
        policy_edge_row_in(row, b->edge + r * POLICY_EDGE_DIM);
    }
}

/* Stage c's: mask1 (in layer 0 and a usable m1), stage b's edges with layer 1's msg_age (that column
 * put again through the door, so every scheme sees it in its own form), m1's rows. */
static void gather1(board_t *b, uint8_t mask1[K])
{
    int r;
    memset(mask1, 0, K);
    for (r = 0; r < K; ++r) {
        uint8_t a = 0;
        const board_entry_t *e = r < b->k && b->mask[r] ? usable(b, r, 1, &a) : NULL;
        if (e) {
            mask1[r] = 1;
            b->m_nbr[r] = e->m[1];
        }
        policy_edge_age_in(obs_age(a, mask1[r]), b->edge + r * POLICY_EDGE_DIM);
    }
}

static size_t finish_m1(board_t *b, uint32_t now_ms, uint8_t *out, size_t cap)
{
    uint8_t mask1[K];
    policy_act_t act[POLICY_ACT_DIM];
    proto_frame_t f;
    gather1(b, mask1);
    policy_stage_c(b->m1_own, b->m_nbr, b->edge, mask1, b->h, act, &b->work);
    memcpy(b->before_action, b->prev_action, sizeof b->before_action);
    b->action_ms = now_ms;
    policy_action_out(act, b->prev_action);
    if (b->episode.flags & PROTO_EPISODE_SAFETY) { /* the motors get the filtered command, and so does
                                                  * next tick's odometry and prev_action feature */
        const int changed = safety_filter(b->nbr, b->n_nbr, b->prev_action);
        b->filtered += (uint32_t)changed;
        b->placement.changed = (uint8_t)(changed ? (b->placement.changed < 255u ? b->placement.changed + 1u : 255u) : 0u);
    }
    memset(&f, 0, sizeof f);
    f.type = PROTO_T_ACTION;
    f.u.action.tick = b->tick;
    f.u.action.u = b->prev_action[0];
    f.u.action.w = b->prev_action[1];
    b->phase = BOARD_WAIT_SENSE;
    return emit(&f, out, cap);
}

static size_t finish_m0(board_t *b, uint32_t now_ms, uint8_t *out, size_t cap)
{
    size_t n;
    gather0(b);
    policy_stage_b(b->m0_own, b->m_nbr, b->edge, b->mask, b->m1_own, &b->work);
    n = send_msg(b, 1, b->m1_own, out, cap);
    b->phase = BOARD_WAIT_M1;
    b->deadline_ms = now_ms + b->layer_timeout_ms;
    if (layer_in(b, 1)) { /* every m1 is in already (those neighbours were faster) */
        n += finish_m1(b, now_ms, out + n, cap - n);
    }
    return n;
}

/* ---- frames ----------------------------------------------------------------------------------- */
static size_t on_episode(board_t *b, const proto_episode_t *e, uint8_t *out, size_t cap)
{
    const int handshake = (e->flags & PROTO_EPISODE_HANDSHAKE) != 0;
    if (e->team_size > PROTO_TEAM_MAX || (handshake && (e->team_size > HANDSHAKE_TEAM_MAX || e->team_size > SHAPE_MAX))) {
        return error(b, PROTO_E_RANGE, PROTO_T_EPISODE, PROTO_EPISODE_TEAM_SIZE_F, out, cap);
    }
    b->episode = *e;
    placement_init(&b->placement, e->id, e->id, e->q); /* with the handshake, again at the go */
    shape_init(&b->shape, e->team_size);
    memset(b->h, 0, sizeof b->h);
    memset(b->prev_action, 0, sizeof b->prev_action);
    memset(b->before_action, 0, sizeof b->before_action);
    b->sense_ms = b->action_ms = 0;
    memset(b->mem.cache, 0, sizeof b->mem.cache); /* another episode: other slots, other clocks */
    b->tick = b->heard_max = 0;
    b->filtered = 0;
    b->ticked = 0;
    b->conflict = 0;
    memset(&b->report, 0, sizeof b->report);
    b->phase = BOARD_WAIT_SENSE;
    if (handshake) {
        handshake_start(&b->mem.handshake, e->team_size, e->id, e->z[0]);
        b->phase = BOARD_HANDSHAKE;
    }
    return 0;
}

/* The operator's go (the first SENSE of a handshake episode): the claim becomes the slot the
 * placement starts with, at its point of the start shape, and the cache takes the handshake's bytes. */
static void go(board_t *b)
{
    const uint8_t slot = handshake_slot(&b->mem.handshake);
    handshake_report(&b->mem.handshake, &b->report);
    b->report.claim = slot;
    memset(b->mem.cache, 0, sizeof b->mem.cache);
    placement_init(&b->placement, b->episode.id, slot, b->shape.pt[slot]);
    b->phase = BOARD_WAIT_SENSE;
}

/* A HANDSHAKE chunk heard during the handshake: merged, or refused and answered (handshake.h). */
static size_t on_handshake(board_t *b, const proto_handshake_t *m, uint8_t *out, size_t cap)
{
    switch (handshake_take(&b->mem.handshake, m)) {
    case HANDSHAKE_OWN_ID:
        ++b->ignored;
        if (b->conflict) {
            return 0;
        }
        b->conflict = 1;
        return error(b, PROTO_E_CONFLICT, PROTO_T_HANDSHAKE, PROTO_HANDSHAKE_SENDER_F, out, cap);
    case HANDSHAKE_BAD_TEAM: return error(b, PROTO_E_RANGE, PROTO_T_HANDSHAKE, PROTO_HANDSHAKE_TEAM_SIZE_F, out, cap);
    case HANDSHAKE_BAD_TABLE: return error(b, PROTO_E_TABLE, PROTO_T_HANDSHAKE, PROTO_HANDSHAKE_R_Z0_F, out, cap);
    default: return 0;
    }
}

/* The handshake's chunks due now, as many as fit out (the caller polls again for the rest). */
static size_t poll_handshake(board_t *b, uint32_t now_ms, uint8_t *out, size_t cap)
{
    proto_frame_t f;
    size_t n = 0;
    f.type = PROTO_T_HANDSHAKE;
    while (cap - n >= WIRE_OF(PROTO_HANDSHAKE_MAX_LEN) && handshake_poll(&b->mem.handshake, now_ms, &f.u.handshake)) {
        n += emit(&f, out + n, cap - n);
    }
    return n;
}

/* The command the motors held since the last SENSE and for how many world steps (board.h): in
 * lockstep the last ACTION, one step; on a free-running board the one before it until the last went
 * out, then the last, over the period its own clock measured.  A period counts at most
 * BOARD_SPAN_MAX steps: past that the board stalled, and its odometry was lost anyway. */
#define BOARD_SPAN_MAX 4.0f
static float held_since(const board_t *b, uint32_t now_ms, float held[2])
{
    const uint32_t period = now_ms - b->sense_ms, late = b->action_ms - b->sense_ms;
    float before = 0.0f, span = 1.0f;
    int i;
    if ((b->episode.flags & PROTO_EPISODE_FREE) && b->ticked && period > 0u) {
        before = late >= period ? 1.0f : (float)late / (float)period;
        span = (float)period / (1000.0f * POLICY_WORLD_DT);
        span = span < BOARD_SPAN_MAX ? span : BOARD_SPAN_MAX;
    }
    for (i = 0; i < 2; ++i) {
        held[i] = before * b->before_action[i] + (1.0f - before) * b->prev_action[i];
    }
    return span;
}

/* The Lamport label of a SENSE: never behind the previous label + 1 nor behind any tick heard. */
static uint32_t label(const board_t *b, uint32_t sensed)
{
    uint32_t t = sensed;
    if (b->ticked && t < b->tick + 1) {
        t = b->tick + 1;
    }
    return t > b->heard_max ? t : b->heard_max;
}

/* The placement's view of the cache at label t: every sender's newest layer-0 copy sent before t. */
static int placement_copies(const board_t *b, uint32_t t, placement_copy_t *copies)
{
    int i, h, n = 0;
    for (i = 0; i < BOARD_CACHE && n < PLACEMENT_COPIES_MAX; ++i) {
        const board_entry_t *e = &b->mem.cache[i];
        if (!(e->have & HAVE(0))) {
            continue;
        }
        for (h = 0; h < 2; ++h) {
            if (e->fc[h].tick < t) {
                copies[n++] = e->fc[h];
                break;
            }
        }
    }
    return n;
}

/* The chunk of an incoming shape this board relays this tick (shape.h), before its layer-0 message. */
static size_t relay_shape(board_t *b, uint8_t *out, size_t cap)
{
    proto_frame_t f;
    f.type = PROTO_T_SHAPE;
    if (!shape_relay(&b->shape, b->tick, b->episode.id, &f.u.shape)) {
        return 0;
    }
    return emit(&f, out, cap);
}

static size_t on_sense(board_t *b, const proto_sense_t *s, uint32_t now_ms, uint8_t *out, size_t cap)
{
    float node[POLICY_NODE_DIM], target[2], held[2], span;
    placement_copy_t copies[BOARD_CACHE];
    int i;
    if (b->phase == BOARD_HANDSHAKE) {
        if (!shape_whole(&b->shape)) { /* no point to drive to yet */
            return error(b, PROTO_E_ORDER, PROTO_T_SHAPE, PROTO_SHAPE_N_PTS_F, out, cap);
        }
        go(b);
    }
    if (b->phase != BOARD_WAIT_SENSE) {
        return error(b, PROTO_E_ORDER, PROTO_T_SENSE, PROTO_SENSE_TICK_F, out, cap);
    }
    span = held_since(b, now_ms, held);
    b->sense_ms = now_ms;
    b->tick = label(b, s->tick);
    b->ticked = 1;
    memcpy(b->vel_body, s->vel_body, sizeof b->vel_body);
    for (i = 0; i < s->n_nbr; ++i) {
        b->nbr[i].id = s->nbr[i].id;
        memcpy(b->nbr[i].rel_pos, s->nbr[i].rel_pos, sizeof b->nbr[i].rel_pos);
        b->nbr[i].rel_heading = s->nbr[i].rel_heading;
    }
    b->n_nbr = s->n_nbr;
    b->k = obs_keep_nearest(b->nbr, s->n_nbr, b->keep);
    if (shape_due(&b->shape, b->tick)) { /* a formation switch: this tick's target is the new shape's */
        placement_switch(&b->placement, b->shape.incoming, (const float(*)[2])b->shape.pt);
        shape_switched(&b->shape, b->tick);
    }
    placement_tick(&b->placement, b->tick, b->vel_body, held, span, b->nbr, s->n_nbr, b->keep, b->k, copies,
               placement_copies(b, b->tick, copies), target);
    obs_node(b->vel_body, b->prev_action, b->episode.z, target, b->nbr, b->keep, b->k, node);
    policy_node_in(node, b->node);
    policy_stage_a(b->node, b->m0_own, &b->work);
    b->phase = BOARD_WAIT_M0;
    b->deadline_ms = now_ms + b->layer_timeout_ms;
    i = (int)relay_shape(b, out, cap);
    i += (int)send_msg(b, 0, b->m0_own, out + i, cap - (size_t)i);
    if (layer_in(b, 0)) { /* alone, or every m0 arrived before this SENSE */
        return (size_t)i + finish_m0(b, now_ms, out + i, cap - (size_t)i);
    }
    return (size_t)i;
}

/* A SHAPE chunk, from a neighbour's relay, a host or a console, in any phase of an episode: held for
 * the switch (before the go: epoch 0, the start shape); one of another team size is answered ERROR
 * (RANGE, team_size). */
static size_t on_shape(board_t *b, const proto_shape_t *m, uint8_t *out, size_t cap)
{
    switch (b->phase == BOARD_HANDSHAKE ? shape_take_start(&b->shape, m) : shape_take(&b->shape, m)) {
    case SHAPE_BAD_TEAM: return error(b, PROTO_E_RANGE, PROTO_T_SHAPE, PROTO_SHAPE_TEAM_SIZE_F, out, cap);
    default: return 0; /* taken, or a repeat or an older shape: nothing to answer */
    }
}

/* A neighbour's message, in any phase of an episode: cached, and the waiting layer goes on if it
 * completed it.  It is decoded first, so a bad one is answered ERROR even when it repeats a good
 * one, and never touches the cache.  m->layer is 0 or 1 (proto_decode answers RANGE to others). */
static size_t on_message(board_t *b, const proto_nbr_msg_t *m, uint32_t now_ms, uint8_t *out, size_t cap)
{
    proto_msg_t msg;
    proto_status_t st;
    policy_msg_t v[H];
    board_entry_t *e;
    if (b->phase == BOARD_HANDSHAKE) {
        if (!shape_whole(&b->shape)) { /* nothing to tick with yet, and the cache's bytes are in use */
            ++b->ignored;
            return 0;
        }
        go(b); /* a neighbour ticks already: the go has come, this board's SENSE is on its way */
    }
    if (proto_msg_decode(m->layer, m->payload, m->payload_len, &msg, &st) != PROTO_E_OK) {
        return error(b, st.code, PROTO_T_NEIGHBOUR_MSG, PROTO_NEIGHBOUR_MSG_R_BYTE_F, out, cap);
    }
    if (policy_msg_in(m->layer, &msg, v) != PROTO_E_OK) {
        return error(b, PROTO_E_MODEL, PROTO_T_NEIGHBOUR_MSG, PROTO_NEIGHBOUR_MSG_R_BYTE_F, out, cap);
    }
    if (m->sender == b->episode.id) { /* another robot with this board's id: a slot claimed twice */
        ++b->ignored;
        if (b->conflict) {
            return 0;
        }
        b->conflict = 1;
        return error(b, PROTO_E_CONFLICT, PROTO_T_NEIGHBOUR_MSG, PROTO_NEIGHBOUR_MSG_SENDER_F, out, cap);
    }
    e = find(b, m->sender);
    if (!takes(b, e, m->layer, m->tick)) {
        ++b->ignored;
        return 0;
    }
    store(b, e, m, &msg, v);
    if (b->phase == BOARD_WAIT_M0 && layer_in(b, 0)) {
        return finish_m0(b, now_ms, out, cap);
    }
    if (b->phase == BOARD_WAIT_M1 && layer_in(b, 1)) {
        return finish_m1(b, now_ms, out, cap);
    }
    return 0;
}

size_t board_on_frame(board_t *b, const uint8_t *wire, size_t len, uint32_t now_ms, uint8_t *out,
                      size_t cap)
{
    proto_frame_t f;
    proto_status_t st;
    if (proto_decode(wire, len, &f, &st) != PROTO_E_OK) {
        return error(b, st.code, st.frame, st.field, out, cap);
    }
    if (f.type == PROTO_T_EPISODE) {
        return on_episode(b, &f.u.episode, out, cap);
    }
    if (f.type == PROTO_T_HELLO) { /* a host that missed the start-up HELLO asks again, any phase */
        return board_hello(b, out, cap);
    }
    if (b->phase == BOARD_NO_EPISODE && f.type == PROTO_T_HANDSHAKE) {
        ++b->ignored; /* a faster neighbour's chunk, heard before this board's EPISODE: no error */
        return 0;
    }
    if (b->phase == BOARD_NO_EPISODE) {
        return error(b, PROTO_E_ORDER, f.type, PROTO_NO_FIELD, out, cap);
    }
    switch (f.type) {
    case PROTO_T_SENSE: return on_sense(b, &f.u.sense, now_ms, out, cap);
    case PROTO_T_NEIGHBOUR_MSG: return on_message(b, &f.u.nbr_msg, now_ms, out, cap);
    case PROTO_T_SHAPE: return on_shape(b, &f.u.shape, out, cap);
    case PROTO_T_HANDSHAKE:
        if (b->phase == BOARD_HANDSHAKE) {
            return on_handshake(b, &f.u.handshake, out, cap);
        }
        ++b->ignored; /* a late chunk: the go has come */
        return 0;
    default: return error(b, PROTO_E_ORDER, f.type, PROTO_NO_FIELD, out, cap); /* a board's own frames */
    }
}

size_t board_reject(board_t *b, int code, int about, unsigned field, uint8_t *out, size_t cap)
{
    return error(b, code, about, field, out, cap);
}

size_t board_poll(board_t *b, uint32_t now_ms, uint8_t *out, size_t cap)
{
    if (b->phase == BOARD_HANDSHAKE) {
        return poll_handshake(b, now_ms, out, cap);
    }
    /* wrap-safe: the signed difference, so a millisecond counter may roll over */
    if ((b->phase != BOARD_WAIT_M0 && b->phase != BOARD_WAIT_M1) || (int32_t)(now_ms - b->deadline_ms) < 0) {
        return 0;
    }
    return b->phase == BOARD_WAIT_M0 ? finish_m0(b, now_ms, out, cap) : finish_m1(b, now_ms, out, cap);
}

uint32_t board_wait_ms(const board_t *b, uint32_t now_ms, uint32_t most)
{
    uint32_t deadline;
    int32_t left;
    if (b->phase == BOARD_HANDSHAKE) {
        if (b->mem.handshake.sending != HANDSHAKE_NO_SEND || b->mem.handshake.owe || !b->mem.handshake.started) {
            return 0;
        }
        deadline = b->mem.handshake.deadline_ms;
    } else if (b->phase == BOARD_WAIT_M0 || b->phase == BOARD_WAIT_M1) {
        deadline = b->deadline_ms;
    } else {
        return most;
    }
    left = (int32_t)(deadline - now_ms);
    if (left <= 0) {
        return 0;
    }
    return (uint32_t)left < most ? (uint32_t)left : most;
}
