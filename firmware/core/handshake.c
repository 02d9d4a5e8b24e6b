/*
 * handshake.c - the slot handshake on one board (handshake.h).
 */
#include "handshake.h"

#include <string.h>

#define CHUNK PROTO_HANDSHAKE_CHUNK
#define NO_SEND HANDSHAKE_NO_SEND

static int has(const uint8_t *bits, unsigned i) { return (bits[i >> 3] >> (i & 7u)) & 1u; }
static void set(uint8_t *bits, unsigned i) { bits[i >> 3] |= (uint8_t)(1u << (i & 7u)); }
static void clear(uint8_t *bits, unsigned i) { bits[i >> 3] &= (uint8_t)~(1u << (i & 7u)); }

static int any(const uint8_t *bits)
{
    unsigned k;
    for (k = 0; k < HANDSHAKE_BITS; ++k) {
        if (bits[k]) {
            return 1;
        }
    }
    return 0;
}

static unsigned max_rounds(const handshake_t *h) { return 2u * h->n + 2u; }

/* A finite float32: NaN and infinities have every exponent bit set. */
static int finite(float x)
{
    uint32_t u;
    memcpy(&u, &x, sizeof u);
    return (u & 0x7F800000u) != 0x7F800000u;
}

static int complete(const handshake_t *h)
{
    unsigned i;
    for (i = 0; i < h->n; ++i) {
        if (!has(h->known, i)) {
            return 0;
        }
    }
    return 1;
}

/* Rank of own code among the known ones, ties by id (hil_sim.start.slots_from_latents). */
static uint8_t rank(const handshake_t *h)
{
    const float me = h->z0[h->id];
    unsigned i, r = 0;
    for (i = 0; i < h->n; ++i) {
        if (has(h->known, i) && (h->z0[i] < me || (h->z0[i] == me && i < h->id))) {
            ++r;
        }
    }
    return (uint8_t)r;
}

void handshake_start(handshake_t *h, uint8_t team_size, uint8_t id, float z0)
{
    memset(h, 0, sizeof *h);
    h->n = team_size;
    h->id = id;
    h->z0[id] = z0;
    set(h->known, id);
    h->claim = PROTO_NO_CLAIM;
    h->sending = NO_SEND;
}

handshake_take_t handshake_take(handshake_t *h, const proto_handshake_t *m)
{
    unsigned k;
    if (m->sender == h->id) { /* a board never hears itself */
        return HANDSHAKE_OWN_ID;
    }
    if (m->team_size != h->n) {
        return HANDSHAKE_BAD_TEAM;
    }
    for (k = 0; k < m->n_codes; ++k) { /* checked whole before anything is merged */
        const unsigned i = m->id[k];
        if (!finite(m->z0[k]) || (has(h->known, i) && memcmp(&h->z0[i], &m->z0[k], sizeof(float)) != 0)) {
            return HANDSHAKE_BAD_TABLE;
        }
    }
    for (k = 0; k < m->n_codes; ++k) {
        h->z0[m->id[k]] = m->z0[k];
        set(h->known, m->id[k]);
    }
    if (h->claim != PROTO_NO_CLAIM && m->claim == h->claim) {
        ++h->conflicts;
    }
    if (!has(h->nbr, m->sender) || m->round > h->round_of[m->sender]) {
        h->round_of[m->sender] = m->round;
    }
    set(h->nbr, m->sender);
    set(h->fresh, m->sender);
    if (m->flags & PROTO_HANDSHAKE_DONE) {
        set(h->done, m->sender);
        clear(h->owed, m->sender);
    } else if (h->finished) {
        set(h->owed, m->sender);
        h->owe = 1;
    }
    return HANDSHAKE_TAKEN;
}

/* Every neighbour heard was heard again since the last send, done or at this round or later.  A
 * done neighbour counts only once heard again too: a done table of several chunks may have come in
 * part (the rest lost), and only the neighbour's answer to this board's next send completes it. */
static int round_complete(const handshake_t *h)
{
    unsigned j;
    if (!any(h->nbr)) {
        return 0;
    }
    for (j = 0; j < h->n; ++j) {
        if (has(h->nbr, j) && !(has(h->fresh, j) && (has(h->done, j) || h->round_of[j] >= h->round))) {
            return 0;
        }
    }
    return 1;
}

static void claim_now(handshake_t *h)
{
    const uint8_t s = rank(h);
    h->provisional |= (uint8_t)!complete(h);
    if (h->claim != PROTO_NO_CLAIM && s != h->claim) {
        ++h->revisions;
    }
    h->claim = s;
}

static void begin_send(handshake_t *h, uint32_t now_ms)
{
    h->sending = 0;
    h->send_round = h->round;
    h->send_flags = h->finished ? PROTO_HANDSHAKE_DONE : 0u;
    h->send_claim = h->claim;
    h->deadline_ms = now_ms + HANDSHAKE_ROUND_MS;
    memset(h->fresh, 0, sizeof h->fresh);
    ++h->sends;
}

/* The send's next chunk holding a known id, into out: 1, or 0 when the send is over. */
static int next_chunk(handshake_t *h, proto_handshake_t *out)
{
    while (h->sending != NO_SEND && (unsigned)h->sending * CHUNK < h->n) {
        const unsigned first = (unsigned)h->sending * CHUNK;
        const unsigned end = first + CHUNK < h->n ? first + CHUNK : h->n;
        unsigned i, k = 0;
        ++h->sending;
        for (i = first; i < end; ++i) {
            if (has(h->known, i)) {
                out->id[k] = (uint8_t)i;
                out->z0[k++] = h->z0[i];
            }
        }
        if (k > 0) {
            out->round = h->send_round;
            out->sender = h->id;
            out->team_size = h->n;
            out->flags = h->send_flags;
            out->claim = h->send_claim;
            out->first = (uint8_t)first;
            out->n_codes = (uint8_t)k;
            return 1;
        }
    }
    h->sending = NO_SEND;
    return 0;
}

int handshake_poll(handshake_t *h, uint32_t now_ms, proto_handshake_t *out)
{
    const int timed_out = (int32_t)(now_ms - h->deadline_ms) >= 0;
    if (h->sending != NO_SEND) {
        return next_chunk(h, out);
    }
    if (!h->finished) {
        if (h->started && !timed_out && !round_complete(h) && !complete(h)) {
            return 0; /* (a board that came to know every code says so at once) */
        }
        h->round = (uint16_t)(h->round + h->started);
        h->started = 1;
        if (complete(h) || h->round >= max_rounds(h)) {
            claim_now(h);
        }
        h->finished = (uint8_t)complete(h);
    } else if (h->owe) {
        h->owe = 0;
    } else if (!(any(h->owed) && timed_out && h->answers < max_rounds(h))) {
        return 0;
    } else {
        ++h->answers;
    }
    begin_send(h, now_ms);
    return next_chunk(h, out);
}

uint8_t handshake_slot(const handshake_t *h)
{
    return h->claim != PROTO_NO_CLAIM ? h->claim : rank(h);
}

void handshake_report(const handshake_t *h, handshake_report_t *out)
{
    out->round = h->round;
    out->conflicts = h->conflicts;
    out->revisions = h->revisions;
    out->sends = h->sends;
    out->claim = h->claim;
    out->finished = h->finished;
    out->provisional = h->provisional;
}
