/*
 * protocol.c - frame codec.  Fields are written byte by byte in little-endian order (never by
 * casting a struct onto the buffer), so the bytes are the same on every core and compiler, and
 * the checks run in the same order as spec/protocol.py's, so both reject a bad frame with the
 * same reason.
 */
#include "protocol.h"

#include <string.h>

#include "cobs.h"
#include "crc16.h"

/* ---- little-endian field access ------------------------------------------------------------- */
static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    put_u16(p, (uint16_t)v);
    put_u16(p + 2, (uint16_t)(v >> 16));
}

static void put_f32(uint8_t *p, float v)
{
    uint32_t bits;
    memcpy(&bits, &v, sizeof bits);
    put_u32(p, bits);
}

static uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }

static uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)get_u16(p) | ((uint32_t)get_u16(p + 2) << 16);
}

static float get_f32(const uint8_t *p)
{
    uint32_t bits = get_u32(p);
    float v;
    memcpy(&v, &bits, sizeof v);
    return v;
}

static int fail(proto_status_t *st, int code, int frame, unsigned field)
{
    st->code = (uint8_t)code;
    st->frame = (uint8_t)frame;
    st->field = (uint16_t)field;
    return code;
}

/* ---- names ---------------------------------------------------------------------------------- */
const char *proto_error_name(int code)
{
    static const char *const names[] = {PROTO_ERROR_NAMES};
    return (code >= 0 && code < PROTO_E_COUNT) ? names[code] : "?";
}

const char *proto_frame_name(int type)
{
    switch (type) {
    case PROTO_T_HELLO: return "HELLO";
    case PROTO_T_EPISODE: return "EPISODE";
    case PROTO_T_SENSE: return "SENSE";
    case PROTO_T_NEIGHBOUR_MSG: return "NEIGHBOUR_MSG";
    case PROTO_T_ACTION: return "ACTION";
    case PROTO_T_ERROR: return "ERROR";
    case PROTO_T_SHAPE: return "SHAPE";
    case PROTO_T_HANDSHAKE: return "HANDSHAKE";
    default: return "?";
    }
}

#define PICK(list)                                                                                 \
    do {                                                                                           \
        static const char *const n[] = {list};                                                     \
        return (field >= 0 && field < (int)(sizeof n / sizeof n[0])) ? n[field] : "-";             \
    } while (0)

const char *proto_field_name(int type, int field)
{
    switch (type) {
    case PROTO_T_HELLO: PICK(PROTO_HELLO_FIELD_NAMES);
    case PROTO_T_EPISODE: PICK(PROTO_EPISODE_FIELD_NAMES);
    case PROTO_T_SENSE: PICK(PROTO_SENSE_FIELD_NAMES);
    case PROTO_T_NEIGHBOUR_MSG: PICK(PROTO_NEIGHBOUR_MSG_FIELD_NAMES);
    case PROTO_T_ACTION: PICK(PROTO_ACTION_FIELD_NAMES);
    case PROTO_T_ERROR: PICK(PROTO_ERROR_FIELD_NAMES);
    case PROTO_T_SHAPE: PICK(PROTO_SHAPE_FIELD_NAMES);
    case PROTO_T_HANDSHAKE: PICK(PROTO_HANDSHAKE_FIELD_NAMES);
    default: return "-";
    }
}

/* ---- semantic ranges (spec/protocol.py _ranges) ------------------------------------------- */
/* A HANDSHAKE chunk: its header against its team (RANGE), its records against the chunk (TABLE:
 * ids ascending, inside first .. first + CHUNK - 1 and the team). */
static int check_handshake(const proto_handshake_t *h, proto_status_t *st)
{
    const int t = PROTO_T_HANDSHAKE;
    unsigned k, end = (unsigned)h->first + PROTO_HANDSHAKE_CHUNK;
    int last = (int)h->first - 1;
    if (h->team_size < 1 || h->team_size > PROTO_TEAM_MAX) {
        return fail(st, PROTO_E_RANGE, t, PROTO_HANDSHAKE_TEAM_SIZE_F);
    }
    if (h->sender >= h->team_size) {
        return fail(st, PROTO_E_RANGE, t, PROTO_HANDSHAKE_SENDER_F);
    }
    if (h->claim != PROTO_NO_CLAIM && h->claim >= h->team_size) {
        return fail(st, PROTO_E_RANGE, t, PROTO_HANDSHAKE_CLAIM_F);
    }
    if (h->flags & ~PROTO_HANDSHAKE_DONE) {
        return fail(st, PROTO_E_RANGE, t, PROTO_HANDSHAKE_FLAGS_F);
    }
    if (h->first % PROTO_HANDSHAKE_CHUNK != 0 || h->first >= h->team_size) {
        return fail(st, PROTO_E_RANGE, t, PROTO_HANDSHAKE_FIRST_F);
    }
    end = end < h->team_size ? end : h->team_size;
    for (k = 0; k < h->n_codes; ++k) {
        if ((int)h->id[k] <= last || h->id[k] >= end) {
            return fail(st, PROTO_E_TABLE, t, PROTO_HANDSHAKE_R_ID_F);
        }
        last = h->id[k];
    }
    return fail(st, PROTO_E_OK, t, PROTO_NO_FIELD);
}

static int check_ranges(const proto_frame_t *f, proto_status_t *st)
{
    switch (f->type) {
    case PROTO_T_EPISODE:
        if (f->u.episode.team_size > PROTO_TEAM_MAX) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_EPISODE_TEAM_SIZE_F);
        }
        if (f->u.episode.team_size < 1) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_EPISODE_TEAM_SIZE_F);
        }
        if (f->u.episode.id >= f->u.episode.team_size) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_EPISODE_ID_F);
        }
        if (f->u.episode.flags & ~PROTO_EPISODE_FLAGS) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_EPISODE_FLAGS_F);
        }
        break;
    case PROTO_T_SENSE:
        if (f->u.sense.n_nbr > PROTO_SENSE_MAX_COUNT) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_SENSE_N_NBR_F);
        }
        break;
    case PROTO_T_NEIGHBOUR_MSG:
        if (f->u.nbr_msg.payload_len > PROTO_NEIGHBOUR_MSG_MAX_COUNT) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_NEIGHBOUR_MSG_PAYLOAD_LEN_F);
        }
        if (f->u.nbr_msg.layer > 1) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_NEIGHBOUR_MSG_LAYER_F);
        }
        break;
    case PROTO_T_ERROR:
        if (f->u.error.code >= PROTO_E_COUNT) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_ERROR_CODE_F);
        }
        break;
    case PROTO_T_SHAPE: {
        const proto_shape_t *sh = &f->u.shape;
        const unsigned left = (unsigned)sh->team_size - sh->first;
        const unsigned chunk = left < PROTO_SHAPE_CHUNK ? left : PROTO_SHAPE_CHUNK;
        if (sh->team_size < 1 || sh->team_size > PROTO_TEAM_MAX) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_SHAPE_TEAM_SIZE_F);
        }
        if (sh->first % PROTO_SHAPE_CHUNK != 0 || sh->first >= sh->team_size) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_SHAPE_FIRST_F);
        }
        if (sh->n_pts != chunk) {
            return fail(st, PROTO_E_RANGE, f->type, PROTO_SHAPE_N_PTS_F);
        }
        break;
    }
    case PROTO_T_HANDSHAKE: return check_handshake(&f->u.handshake, st);
    default:
        break;
    }
    return fail(st, PROTO_E_OK, f->type, PROTO_NO_FIELD);
}

/* ---- payloads ------------------------------------------------------------------------------- */
/* Writes f's payload at p (room for PROTO_BODY_MAX); returns its length. */
static size_t put_payload(const proto_frame_t *f, uint8_t *p)
{
    size_t k;
    switch (f->type) {
    case PROTO_T_HELLO: {
        const proto_hello_t *h = &f->u.hello;
        put_u32(p + PROTO_HELLO_BOARD_ID_OFF, h->board_id);
        put_u32(p + PROTO_HELLO_FW_VERSION_OFF, h->fw_version);
        put_u16(p + PROTO_HELLO_CONTRACT_VERSION_OFF, h->contract_version);
        memcpy(p + PROTO_HELLO_MODEL_HASH_OFF, h->model_hash, PROTO_MODEL_HASH_BYTES);
        return PROTO_HELLO_FIXED_LEN;
    }
    case PROTO_T_EPISODE: {
        const proto_episode_t *e = &f->u.episode;
        p[PROTO_EPISODE_TEAM_SIZE_OFF] = e->team_size;
        p[PROTO_EPISODE_ID_OFF] = e->id;
        for (k = 0; k < PROTO_LATENT_DIM; ++k) {
            put_f32(p + PROTO_EPISODE_Z_OFF + 4 * k, e->z[k]);
        }
        put_f32(p + PROTO_EPISODE_Q_OFF, e->q[0]);
        put_f32(p + PROTO_EPISODE_Q_OFF + 4, e->q[1]);
        p[PROTO_EPISODE_FLAGS_OFF] = e->flags;
        return PROTO_EPISODE_FIXED_LEN;
    }
    case PROTO_T_SENSE: {
        const proto_sense_t *s = &f->u.sense;
        put_u32(p + PROTO_SENSE_TICK_OFF, s->tick);
        put_f32(p + PROTO_SENSE_VEL_BODY_OFF, s->vel_body[0]);
        put_f32(p + PROTO_SENSE_VEL_BODY_OFF + 4, s->vel_body[1]);
        p[PROTO_SENSE_N_NBR_OFF] = s->n_nbr;
        for (k = 0; k < s->n_nbr; ++k) {
            uint8_t *r = p + PROTO_SENSE_FIXED_LEN + PROTO_SENSE_REC_LEN * k;
            r[PROTO_SENSE_R_ID_OFF] = s->nbr[k].id;
            put_f32(r + PROTO_SENSE_R_REL_POS_OFF, s->nbr[k].rel_pos[0]);
            put_f32(r + PROTO_SENSE_R_REL_POS_OFF + 4, s->nbr[k].rel_pos[1]);
            put_f32(r + PROTO_SENSE_R_REL_HEADING_OFF, s->nbr[k].rel_heading);
        }
        return PROTO_SENSE_FIXED_LEN + PROTO_SENSE_REC_LEN * (size_t)s->n_nbr;
    }
    case PROTO_T_NEIGHBOUR_MSG: {
        const proto_nbr_msg_t *m = &f->u.nbr_msg;
        put_u32(p + PROTO_NEIGHBOUR_MSG_TICK_OFF, m->tick);
        p[PROTO_NEIGHBOUR_MSG_LAYER_OFF] = m->layer;
        p[PROTO_NEIGHBOUR_MSG_SENDER_OFF] = m->sender;
        p[PROTO_NEIGHBOUR_MSG_PAYLOAD_LEN_OFF] = m->payload_len;
        memcpy(p + PROTO_NEIGHBOUR_MSG_FIXED_LEN, m->payload, m->payload_len);
        return PROTO_NEIGHBOUR_MSG_FIXED_LEN + (size_t)m->payload_len;
    }
    case PROTO_T_ACTION:
        put_u32(p + PROTO_ACTION_TICK_OFF, f->u.action.tick);
        put_f32(p + PROTO_ACTION_U_OFF, f->u.action.u);
        put_f32(p + PROTO_ACTION_W_OFF, f->u.action.w);
        return PROTO_ACTION_FIXED_LEN;
    case PROTO_T_ERROR:
        p[PROTO_ERROR_CODE_OFF] = f->u.error.code;
        p[PROTO_ERROR_ABOUT_OFF] = f->u.error.about;
        put_u16(p + PROTO_ERROR_DETAIL_OFF, f->u.error.detail);
        put_u32(p + PROTO_ERROR_COUNT_OFF, f->u.error.count);
        return PROTO_ERROR_FIXED_LEN;
    case PROTO_T_SHAPE: {
        const proto_shape_t *sh = &f->u.shape;
        put_u32(p + PROTO_SHAPE_TICK_OFF, sh->tick);
        p[PROTO_SHAPE_SENDER_OFF] = sh->sender;
        p[PROTO_SHAPE_EPOCH_OFF] = sh->epoch;
        put_u32(p + PROTO_SHAPE_AT_OFF, sh->at);
        p[PROTO_SHAPE_TEAM_SIZE_OFF] = sh->team_size;
        p[PROTO_SHAPE_FIRST_OFF] = sh->first;
        p[PROTO_SHAPE_N_PTS_OFF] = sh->n_pts;
        for (k = 0; k < sh->n_pts; ++k) {
            uint8_t *r = p + PROTO_SHAPE_FIXED_LEN + PROTO_SHAPE_REC_LEN * k;
            put_f32(r + PROTO_SHAPE_R_Q_OFF, sh->pt[k][0]);
            put_f32(r + PROTO_SHAPE_R_Q_OFF + 4, sh->pt[k][1]);
        }
        return PROTO_SHAPE_FIXED_LEN + PROTO_SHAPE_REC_LEN * (size_t)sh->n_pts;
    }
    case PROTO_T_HANDSHAKE: {
        const proto_handshake_t *h = &f->u.handshake;
        put_u16(p + PROTO_HANDSHAKE_ROUND_OFF, h->round);
        p[PROTO_HANDSHAKE_SENDER_OFF] = h->sender;
        p[PROTO_HANDSHAKE_TEAM_SIZE_OFF] = h->team_size;
        p[PROTO_HANDSHAKE_FLAGS_OFF] = h->flags;
        p[PROTO_HANDSHAKE_CLAIM_OFF] = h->claim;
        p[PROTO_HANDSHAKE_FIRST_OFF] = h->first;
        p[PROTO_HANDSHAKE_N_CODES_OFF] = h->n_codes;
        for (k = 0; k < h->n_codes; ++k) {
            uint8_t *r = p + PROTO_HANDSHAKE_FIXED_LEN + PROTO_HANDSHAKE_REC_LEN * k;
            r[PROTO_HANDSHAKE_R_ID_OFF] = h->id[k];
            put_f32(r + PROTO_HANDSHAKE_R_Z0_OFF, h->z0[k]);
        }
        return PROTO_HANDSHAKE_FIXED_LEN + PROTO_HANDSHAKE_REC_LEN * (size_t)h->n_codes;
    }
    default:
        break;
    }
    return 0;
}

/* Reads a payload whose length has been checked against the frame's layout. */
static void get_payload(proto_frame_t *f, const uint8_t *p)
{
    size_t k;
    switch (f->type) {
    case PROTO_T_HELLO: {
        proto_hello_t *h = &f->u.hello;
        h->board_id = get_u32(p + PROTO_HELLO_BOARD_ID_OFF);
        h->fw_version = get_u32(p + PROTO_HELLO_FW_VERSION_OFF);
        h->contract_version = get_u16(p + PROTO_HELLO_CONTRACT_VERSION_OFF);
        memcpy(h->model_hash, p + PROTO_HELLO_MODEL_HASH_OFF, PROTO_MODEL_HASH_BYTES);
        break;
    }
    case PROTO_T_EPISODE: {
        proto_episode_t *e = &f->u.episode;
        for (k = 0; k < PROTO_LATENT_DIM; ++k) {
            e->z[k] = get_f32(p + PROTO_EPISODE_Z_OFF + 4 * k);
        }
        e->q[0] = get_f32(p + PROTO_EPISODE_Q_OFF);
        e->q[1] = get_f32(p + PROTO_EPISODE_Q_OFF + 4);
        break;
    }
    case PROTO_T_SENSE: {
        proto_sense_t *s = &f->u.sense;
        s->tick = get_u32(p + PROTO_SENSE_TICK_OFF);
        s->vel_body[0] = get_f32(p + PROTO_SENSE_VEL_BODY_OFF);
        s->vel_body[1] = get_f32(p + PROTO_SENSE_VEL_BODY_OFF + 4);
        for (k = 0; k < s->n_nbr; ++k) {
            const uint8_t *r = p + PROTO_SENSE_FIXED_LEN + PROTO_SENSE_REC_LEN * k;
            s->nbr[k].id = r[PROTO_SENSE_R_ID_OFF];
            s->nbr[k].rel_pos[0] = get_f32(r + PROTO_SENSE_R_REL_POS_OFF);
            s->nbr[k].rel_pos[1] = get_f32(r + PROTO_SENSE_R_REL_POS_OFF + 4);
            s->nbr[k].rel_heading = get_f32(r + PROTO_SENSE_R_REL_HEADING_OFF);
        }
        break;
    }
    case PROTO_T_NEIGHBOUR_MSG: {
        proto_nbr_msg_t *m = &f->u.nbr_msg;
        m->tick = get_u32(p + PROTO_NEIGHBOUR_MSG_TICK_OFF);
        m->sender = p[PROTO_NEIGHBOUR_MSG_SENDER_OFF];
        memcpy(m->payload, p + PROTO_NEIGHBOUR_MSG_FIXED_LEN, m->payload_len);
        break;
    }
    case PROTO_T_ACTION:
        f->u.action.tick = get_u32(p + PROTO_ACTION_TICK_OFF);
        f->u.action.u = get_f32(p + PROTO_ACTION_U_OFF);
        f->u.action.w = get_f32(p + PROTO_ACTION_W_OFF);
        break;
    case PROTO_T_ERROR:
        f->u.error.about = p[PROTO_ERROR_ABOUT_OFF];
        f->u.error.detail = get_u16(p + PROTO_ERROR_DETAIL_OFF);
        f->u.error.count = get_u32(p + PROTO_ERROR_COUNT_OFF);
        break;
    case PROTO_T_SHAPE: {
        proto_shape_t *sh = &f->u.shape;
        sh->tick = get_u32(p + PROTO_SHAPE_TICK_OFF);
        sh->sender = p[PROTO_SHAPE_SENDER_OFF];
        sh->epoch = p[PROTO_SHAPE_EPOCH_OFF];
        sh->at = get_u32(p + PROTO_SHAPE_AT_OFF);
        for (k = 0; k < sh->n_pts; ++k) {
            const uint8_t *r = p + PROTO_SHAPE_FIXED_LEN + PROTO_SHAPE_REC_LEN * k;
            sh->pt[k][0] = get_f32(r + PROTO_SHAPE_R_Q_OFF);
            sh->pt[k][1] = get_f32(r + PROTO_SHAPE_R_Q_OFF + 4);
        }
        break;
    }
    case PROTO_T_HANDSHAKE:
        for (k = 0; k < f->u.handshake.n_codes; ++k) {
            f->u.handshake.z0[k] = get_f32(p + PROTO_HANDSHAKE_FIXED_LEN + PROTO_HANDSHAKE_REC_LEN * k +
                                           PROTO_HANDSHAKE_R_Z0_OFF);
        }
        break;
    default:
        break;
    }
}

/* Layout of a type: fixed part, record stride, count-field offset (-1: none), max count. */
typedef struct {
    size_t fixed, rec;
    int count_off;
    unsigned count_field, max_count;
} layout_t;

static int layout_of(int type, layout_t *l)
{
    static const layout_t none = {0, 0, -1, PROTO_NO_FIELD, 0};
    *l = none;
    switch (type) {
    case PROTO_T_HELLO: l->fixed = PROTO_HELLO_FIXED_LEN; return 1;
    case PROTO_T_ACTION: l->fixed = PROTO_ACTION_FIXED_LEN; return 1;
    case PROTO_T_ERROR: l->fixed = PROTO_ERROR_FIXED_LEN; return 1;
    case PROTO_T_EPISODE: l->fixed = PROTO_EPISODE_FIXED_LEN; return 1;
    case PROTO_T_SENSE:
        l->fixed = PROTO_SENSE_FIXED_LEN;
        l->rec = PROTO_SENSE_REC_LEN;
        l->count_off = PROTO_SENSE_N_NBR_OFF;
        l->count_field = PROTO_SENSE_N_NBR_F;
        l->max_count = PROTO_SENSE_MAX_COUNT;
        return 1;
    case PROTO_T_NEIGHBOUR_MSG:
        l->fixed = PROTO_NEIGHBOUR_MSG_FIXED_LEN;
        l->rec = PROTO_NEIGHBOUR_MSG_REC_LEN;
        l->count_off = PROTO_NEIGHBOUR_MSG_PAYLOAD_LEN_OFF;
        l->count_field = PROTO_NEIGHBOUR_MSG_PAYLOAD_LEN_F;
        l->max_count = PROTO_NEIGHBOUR_MSG_MAX_COUNT;
        return 1;
    case PROTO_T_SHAPE:
        l->fixed = PROTO_SHAPE_FIXED_LEN;
        l->rec = PROTO_SHAPE_REC_LEN;
        l->count_off = PROTO_SHAPE_N_PTS_OFF;
        l->count_field = PROTO_SHAPE_N_PTS_F;
        l->max_count = PROTO_SHAPE_MAX_COUNT;
        return 1;
    case PROTO_T_HANDSHAKE:
        l->fixed = PROTO_HANDSHAKE_FIXED_LEN;
        l->rec = PROTO_HANDSHAKE_REC_LEN;
        l->count_off = PROTO_HANDSHAKE_N_CODES_OFF;
        l->count_field = PROTO_HANDSHAKE_N_CODES_F;
        l->max_count = PROTO_HANDSHAKE_MAX_COUNT;
        return 1;
    default: return 0;
    }
}

/* ---- frames --------------------------------------------------------------------------------- */
int proto_encode(const proto_frame_t *f, uint8_t *out, size_t cap, size_t *len, proto_status_t *st)
{
    uint8_t body[PROTO_BODY_MAX];
    layout_t l;
    size_t n, w;
    int rc;
    if (!layout_of(f->type, &l)) {
        return fail(st, PROTO_E_TYPE, f->type, PROTO_NO_FIELD);
    }
    rc = check_ranges(f, st);
    if (rc != PROTO_E_OK) {
        return rc;
    }
    body[0] = PROTO_VERSION;
    body[1] = f->type;
    n = PROTO_HEADER_LEN + put_payload(f, body + PROTO_HEADER_LEN);
    put_u16(body + n, crc16_ccitt_false(body, n));
    n += PROTO_CRC_LEN;
    w = cap > 0 ? cobs_encode(body, n, out, cap - 1) : 0;
    if (w == 0) {
        return fail(st, PROTO_E_NOSPACE, f->type, PROTO_NO_FIELD);
    }
    out[w] = 0;
    *len = w + 1;
    return fail(st, PROTO_E_OK, f->type, PROTO_NO_FIELD);
}

int proto_decode(const uint8_t *wire, size_t len, proto_frame_t *f, proto_status_t *st)
{
    uint8_t body[PROTO_WIRE_MAX]; /* a decoded frame is never longer than its encoding */
    const uint8_t *p;
    layout_t l;
    size_t n, plen, count;
    int type;
    if (len > 0 && wire[len - 1] == 0) {
        --len;
    }
    if (len > PROTO_WIRE_MAX) {
        return fail(st, PROTO_E_OVERSIZE, 0, PROTO_NO_FIELD);
    }
    if (cobs_decode(wire, len, body, sizeof body, &n) != 0) {
        return fail(st, PROTO_E_COBS, 0, PROTO_NO_FIELD);
    }
    if (n > PROTO_BODY_MAX) {
        return fail(st, PROTO_E_OVERSIZE, 0, PROTO_NO_FIELD);
    }
    if (n < PROTO_HEADER_LEN + PROTO_CRC_LEN) {
        return fail(st, PROTO_E_SHORT, 0, PROTO_NO_FIELD);
    }
    type = body[1];
    if (get_u16(body + n - PROTO_CRC_LEN) != crc16_ccitt_false(body, n - PROTO_CRC_LEN)) {
        return fail(st, PROTO_E_CRC, type, PROTO_NO_FIELD);
    }
    if (body[0] != PROTO_VERSION) {
        return fail(st, PROTO_E_VERSION, type, PROTO_NO_FIELD);
    }
    if (!layout_of(type, &l)) {
        return fail(st, PROTO_E_TYPE, type, PROTO_NO_FIELD);
    }
    p = body + PROTO_HEADER_LEN;
    plen = n - PROTO_HEADER_LEN - PROTO_CRC_LEN;
    if (plen > l.fixed + l.rec * l.max_count) {
        return fail(st, PROTO_E_OVERSIZE, type, PROTO_NO_FIELD);
    }
    if (plen < l.fixed) {
        return fail(st, PROTO_E_SHORT, type, PROTO_NO_FIELD);
    }
    count = l.count_off >= 0 ? p[l.count_off] : 0;
    if (count > l.max_count) {
        return fail(st, PROTO_E_RANGE, type, l.count_field);
    }
    if (plen != l.fixed + l.rec * count) {
        return fail(st, PROTO_E_LENGTH, type, l.count_field);
    }
    /* the fields the range checks read, then the checks, then the rest */
    memset(f, 0, sizeof *f);
    f->type = (uint8_t)type;
    switch (type) {
    case PROTO_T_EPISODE:
        f->u.episode.team_size = p[PROTO_EPISODE_TEAM_SIZE_OFF];
        f->u.episode.id = p[PROTO_EPISODE_ID_OFF];
        f->u.episode.flags = p[PROTO_EPISODE_FLAGS_OFF];
        break;
    case PROTO_T_SENSE: f->u.sense.n_nbr = (uint8_t)count; break;
    case PROTO_T_NEIGHBOUR_MSG:
        f->u.nbr_msg.payload_len = (uint8_t)count;
        f->u.nbr_msg.layer = p[PROTO_NEIGHBOUR_MSG_LAYER_OFF];
        break;
    case PROTO_T_ERROR: f->u.error.code = p[PROTO_ERROR_CODE_OFF]; break;
    case PROTO_T_SHAPE:
        f->u.shape.n_pts = (uint8_t)count;
        f->u.shape.team_size = p[PROTO_SHAPE_TEAM_SIZE_OFF];
        f->u.shape.first = p[PROTO_SHAPE_FIRST_OFF];
        break;
    case PROTO_T_HANDSHAKE: { /* the header and the ids: every range check reads them */
        proto_handshake_t *h = &f->u.handshake;
        size_t k;
        h->n_codes = (uint8_t)count;
        h->round = get_u16(p + PROTO_HANDSHAKE_ROUND_OFF);
        h->sender = p[PROTO_HANDSHAKE_SENDER_OFF];
        h->team_size = p[PROTO_HANDSHAKE_TEAM_SIZE_OFF];
        h->flags = p[PROTO_HANDSHAKE_FLAGS_OFF];
        h->claim = p[PROTO_HANDSHAKE_CLAIM_OFF];
        h->first = p[PROTO_HANDSHAKE_FIRST_OFF];
        for (k = 0; k < count; ++k) {
            h->id[k] = p[PROTO_HANDSHAKE_FIXED_LEN + PROTO_HANDSHAKE_REC_LEN * k + PROTO_HANDSHAKE_R_ID_OFF];
        }
        break;
    }
    default: break;
    }
    if (check_ranges(f, st) != PROTO_E_OK) {
        return st->code;
    }
    get_payload(f, p);
    return fail(st, PROTO_E_OK, type, PROTO_NO_FIELD);
}

/* ---- stream ---------------------------------------------------------------------------------- */
void proto_rx_init(proto_rx_t *rx)
{
    rx->len = 0;
    rx->dropping = 0;
}

int proto_rx_push(proto_rx_t *rx, uint8_t byte)
{
    if (byte == 0) {
        int n = rx->dropping ? -1 : (int)rx->len;
        rx->len = 0;
        rx->dropping = 0;
        return n;
    }
    if (rx->dropping) {
        return 0;
    }
    if (rx->len == sizeof rx->buf) {
        rx->dropping = 1;
        return 0;
    }
    rx->buf[rx->len++] = byte;
    return 0;
}

/* ---- NEIGHBOUR_MSG payloads ------------------------------------------------------------------ */
#define MSG_FRAME PROTO_T_NEIGHBOUR_MSG
#define MSG_PAYLOAD_F PROTO_NEIGHBOUR_MSG_R_BYTE_F

static size_t msg_len(int layer, int encoding, int count)
{
    size_t elem = encoding == PROTO_MSG_ENC_F32 ? 4u : 2u;
    return PROTO_MSG_HEAD_LEN + elem * (size_t)count + (layer == 0 ? PROTO_MSG0_EXTRA_LEN : 0u);
}

size_t proto_msg_encode(int layer, const proto_msg_t *msg, uint8_t *out, size_t cap, proto_status_t *st)
{
    size_t need, k;
    uint8_t *x;
    if (layer != 0 && layer != 1) {
        fail(st, PROTO_E_RANGE, MSG_FRAME, PROTO_NEIGHBOUR_MSG_LAYER_F);
        return 0;
    }
    if (msg->encoding != PROTO_MSG_ENC_F32 && msg->encoding != PROTO_MSG_ENC_Q16) {
        fail(st, PROTO_E_RANGE, MSG_FRAME, MSG_PAYLOAD_F);
        return 0;
    }
    if (msg->count > PROTO_MSG_MAX_ELEMS) {
        fail(st, PROTO_E_OVERSIZE, MSG_FRAME, MSG_PAYLOAD_F);
        return 0;
    }
    need = msg_len(layer, msg->encoding, msg->count);
    if (need > cap) {
        fail(st, PROTO_E_NOSPACE, MSG_FRAME, MSG_PAYLOAD_F);
        return 0;
    }
    out[PROTO_MSG_ENCODING_OFF] = msg->encoding;
    out[PROTO_MSG_FRAC_OFF] = msg->encoding == PROTO_MSG_ENC_Q16 ? msg->frac : 0;
    out[PROTO_MSG_COUNT_OFF] = msg->count;
    x = out + PROTO_MSG_HEAD_LEN;
    for (k = 0; k < msg->count; ++k) {
        if (msg->encoding == PROTO_MSG_ENC_F32) {
            put_f32(x + 4 * k, msg->m.f[k]);
        } else {
            put_u16(x + 2 * k, (uint16_t)msg->m.q[k]);
        }
    }
    if (layer == 0) {
        x += (msg->encoding == PROTO_MSG_ENC_F32 ? 4u : 2u) * msg->count;
        for (k = 0; k < PROTO_LATENT_DIM; ++k) {
            put_f32(x + PROTO_MSG0_Z_OFF + 4 * k, msg->z[k]);
        }
        put_f32(x + PROTO_MSG0_V_BODY_OFF, msg->v_body[0]);
        put_f32(x + PROTO_MSG0_V_BODY_OFF + 4, msg->v_body[1]);
        x[PROTO_MSG0_SLOT_OFF] = msg->slot;
        put_f32(x + PROTO_MSG0_Q_OFF, msg->q[0]);
        put_f32(x + PROTO_MSG0_Q_OFF + 4, msg->q[1]);
        for (k = 0; k < 4; ++k) {
            put_f32(x + PROTO_MSG0_PLACEMENT_OFF + 4 * k, msg->placement[k]);
        }
        x[PROTO_MSG0_PROP_OFF] = msg->prop;
        x[PROTO_MSG0_BLOCKED_OFF] = msg->blocked;
        x[PROTO_MSG0_SHAPE_OFF] = msg->shape;
    }
    fail(st, PROTO_E_OK, MSG_FRAME, PROTO_NO_FIELD);
    return need;
}

int proto_msg_decode(int layer, const uint8_t *payload, size_t len, proto_msg_t *msg, proto_status_t *st)
{
    const uint8_t *x;
    size_t k;
    if (layer != 0 && layer != 1) {
        return fail(st, PROTO_E_RANGE, MSG_FRAME, PROTO_NEIGHBOUR_MSG_LAYER_F);
    }
    if (len < PROTO_MSG_HEAD_LEN) {
        return fail(st, PROTO_E_SHORT, MSG_FRAME, MSG_PAYLOAD_F);
    }
    memset(msg, 0, sizeof *msg);
    msg->encoding = payload[PROTO_MSG_ENCODING_OFF];
    msg->frac = payload[PROTO_MSG_FRAC_OFF];
    msg->count = payload[PROTO_MSG_COUNT_OFF];
    if (msg->encoding != PROTO_MSG_ENC_F32 && msg->encoding != PROTO_MSG_ENC_Q16) {
        return fail(st, PROTO_E_RANGE, MSG_FRAME, MSG_PAYLOAD_F);
    }
    if (msg->count > PROTO_MSG_MAX_ELEMS) {
        return fail(st, PROTO_E_RANGE, MSG_FRAME, MSG_PAYLOAD_F);
    }
    if (len != msg_len(layer, msg->encoding, msg->count)) {
        return fail(st, PROTO_E_LENGTH, MSG_FRAME, MSG_PAYLOAD_F);
    }
    x = payload + PROTO_MSG_HEAD_LEN;
    for (k = 0; k < msg->count; ++k) {
        if (msg->encoding == PROTO_MSG_ENC_F32) {
            msg->m.f[k] = get_f32(x + 4 * k);
        } else {
            msg->m.q[k] = (int16_t)get_u16(x + 2 * k);
        }
    }
    if (layer == 0) {
        x += (msg->encoding == PROTO_MSG_ENC_F32 ? 4u : 2u) * msg->count;
        for (k = 0; k < PROTO_LATENT_DIM; ++k) {
            msg->z[k] = get_f32(x + PROTO_MSG0_Z_OFF + 4 * k);
        }
        msg->v_body[0] = get_f32(x + PROTO_MSG0_V_BODY_OFF);
        msg->v_body[1] = get_f32(x + PROTO_MSG0_V_BODY_OFF + 4);
        msg->slot = x[PROTO_MSG0_SLOT_OFF];
        msg->q[0] = get_f32(x + PROTO_MSG0_Q_OFF);
        msg->q[1] = get_f32(x + PROTO_MSG0_Q_OFF + 4);
        for (k = 0; k < 4; ++k) {
            msg->placement[k] = get_f32(x + PROTO_MSG0_PLACEMENT_OFF + 4 * k);
        }
        msg->prop = x[PROTO_MSG0_PROP_OFF];
        msg->blocked = x[PROTO_MSG0_BLOCKED_OFF];
        msg->shape = x[PROTO_MSG0_SHAPE_OFF];
    }
    return fail(st, PROTO_E_OK, MSG_FRAME, PROTO_NO_FIELD);
}
