/*
 * shape.c - the next shape's flood and switch on one board (shape.h).
 */
#include "shape.h"

#include <string.h>

typedef char shape_chunks_fit_the_mask[(SHAPE_CHUNKS <= 32) ? 1 : -1];

static unsigned n_chunks(const shape_t *s)
{
    return ((unsigned)s->n + PROTO_SHAPE_CHUNK - 1) / PROTO_SHAPE_CHUNK;
}

static uint32_t all_chunks(const shape_t *s)
{
    const unsigned chunks = n_chunks(s);
    return chunks >= 32 ? 0xFFFFFFFFu : ((1u << chunks) - 1u);
}

void shape_init(shape_t *s, uint8_t team_size)
{
    memset(s, 0, sizeof *s);
    s->n = team_size;
}

shape_take_t shape_take(shape_t *s, const proto_shape_t *m)
{
    const int8_t newer = (int8_t)(uint8_t)(m->epoch - s->incoming);
    const unsigned c = m->first / PROTO_SHAPE_CHUNK;
    if (m->team_size != s->n || m->team_size > SHAPE_MAX) {
        return SHAPE_BAD_TEAM;
    }
    if (newer < 0 || (newer == 0 && s->incoming == s->epoch)) {
        return SHAPE_IGNORED; /* an older shape, or the one in use */
    }
    if (newer > 0) { /* a newer shape: what was held of an older incoming one is dropped */
        s->incoming = m->epoch;
        s->at = m->at;
        s->have = 0;
        s->next = 0;
        s->relaying = 1;
    }
    if (s->have & (1u << c)) {
        return SHAPE_IGNORED;
    }
    memcpy(s->pt[m->first], m->pt, sizeof(float) * 2u * m->n_pts);
    s->have |= 1u << c;
    return SHAPE_TAKEN;
}

shape_take_t shape_take_start(shape_t *s, const proto_shape_t *m)
{
    const unsigned c = m->first / PROTO_SHAPE_CHUNK;
    if (m->team_size != s->n || m->team_size > SHAPE_MAX) {
        return SHAPE_BAD_TEAM;
    }
    if (m->epoch != 0 || (s->have & (1u << c))) {
        return SHAPE_IGNORED;
    }
    memcpy(s->pt[m->first], m->pt, sizeof(float) * 2u * m->n_pts);
    s->have |= 1u << c;
    return SHAPE_TAKEN;
}

int shape_whole(const shape_t *s) { return s->have == all_chunks(s); }

int shape_due(const shape_t *s, uint32_t t)
{
    return s->incoming != s->epoch && s->have == all_chunks(s) && (int32_t)(t - s->at) >= 0;
}

void shape_switched(shape_t *s, uint32_t t)
{
    s->epoch = s->incoming;
    s->relay_until = t + SHAPE_RELAY_TICKS;
}

int shape_relay(shape_t *s, uint32_t t, uint8_t sender, proto_shape_t *out)
{
    const unsigned chunks = n_chunks(s);
    unsigned k, c = 0;
    if (!s->relaying || s->have == 0) {
        return 0;
    }
    if (s->incoming == s->epoch && (int32_t)(t - s->relay_until) >= 0) {
        s->relaying = 0; /* switched long enough ago: every neighbour had its chances */
        return 0;
    }
    for (k = 0; k < chunks; ++k) { /* the next held chunk, round robin */
        c = (s->next + k) % chunks;
        if (s->have & (1u << c)) {
            break;
        }
    }
    s->next = (uint8_t)((c + 1) % chunks);
    out->tick = t;
    out->sender = sender;
    out->epoch = s->incoming;
    out->at = s->at;
    out->team_size = s->n;
    out->first = (uint8_t)(c * PROTO_SHAPE_CHUNK);
    out->n_pts = (uint8_t)((s->n - out->first) < PROTO_SHAPE_CHUNK ? (s->n - out->first) : PROTO_SHAPE_CHUNK);
    memcpy(out->pt, s->pt[out->first], sizeof(float) * 2u * out->n_pts);
    return 1;
}
