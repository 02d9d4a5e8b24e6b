/*
 * protocol.h - the board wire protocol (firmware/PROTOCOL.md): frames as C structs, their
 * encoder and decoder, and the NEIGHBOUR_MSG payload layouts.  Layout constants come from
 * protocol_defs.h, generated from spec/protocol.py (the one definition; the Python codec there
 * is tested byte for byte against this one).  No malloc, no static state: every buffer is the
 * caller's, and the largest frame is PROTO_WIRE_MAX bytes on the wire.
 */
#ifndef PROTOCOL_H
#define PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#include "protocol_defs.h"

typedef struct {
    uint32_t board_id;
    uint32_t fw_version;
    uint16_t contract_version;
    uint8_t model_hash[PROTO_MODEL_HASH_BYTES];
} proto_hello_t;

typedef struct {
    uint8_t team_size;
    uint8_t id; /* the robot's number in the team; without PROTO_EPISODE_HANDSHAKE also its slot */
    float z[PROTO_LATENT_DIM];
    float q[2]; /* the starting slot's point of the shape, metres (not with PROTO_EPISODE_HANDSHAKE) */
    uint8_t flags; /* PROTO_EPISODE_SAFETY: the safety layer on; PROTO_EPISODE_FREE: free-running;
                    * PROTO_EPISODE_HANDSHAKE: the board claims its slot (handshake.h) */
} proto_episode_t;

typedef struct {
    uint8_t id;
    float rel_pos[2];
    float rel_heading;
} proto_nbr_t;

typedef struct {
    uint32_t tick;
    float vel_body[2];
    uint8_t n_nbr;
    proto_nbr_t nbr[PROTO_SENSE_MAX_COUNT];
} proto_sense_t;

typedef struct {
    uint32_t tick;
    uint8_t layer;
    uint8_t sender;
    uint8_t payload_len;
    uint8_t payload[PROTO_NEIGHBOUR_MSG_MAX_COUNT];
} proto_nbr_msg_t;

typedef struct {
    uint32_t tick;
    float u;
    float w;
} proto_action_t;

typedef struct {
    uint8_t code;
    uint8_t about;
    uint16_t detail;
    uint32_t count;
} proto_error_frame_t;

/* One chunk of a shape on its way to every board (formation switching, shape.h). */
typedef struct {
    uint32_t tick;   /* the sender's tick label (0 from a console) */
    uint8_t sender;  /* robot id, PROTO_CONSOLE: a host or a serial console */
    uint8_t epoch;   /* the shape's number: 0 the EPISODE's, +1 per switch (mod 256) */
    uint32_t at;     /* the tick label from which every board holds it */
    uint8_t team_size;
    uint8_t first;   /* slot of pt[0]: a multiple of PROTO_SHAPE_CHUNK */
    uint8_t n_pts;
    float pt[PROTO_SHAPE_MAX_COUNT][2];
} proto_shape_t;

/* One chunk of a board's code table (the slot handshake, handshake.h). */
typedef struct {
    uint16_t round;
    uint8_t sender;
    uint8_t team_size;
    uint8_t flags;   /* PROTO_HANDSHAKE_DONE: the table is complete, the claim final */
    uint8_t claim;   /* PROTO_NO_CLAIM: none yet */
    uint8_t first;   /* the first id this chunk covers: a multiple of PROTO_HANDSHAKE_CHUNK */
    uint8_t n_codes;
    uint8_t id[PROTO_HANDSHAKE_MAX_COUNT]; /* ascending, inside the chunk and the team */
    float z0[PROTO_HANDSHAKE_MAX_COUNT];
} proto_handshake_t;

typedef struct {
    uint8_t type; /* PROTO_T_* */
    union {
        proto_hello_t hello;
        proto_episode_t episode;
        proto_sense_t sense;
        proto_nbr_msg_t nbr_msg;
        proto_action_t action;
        proto_error_frame_t error;
        proto_shape_t shape;
        proto_handshake_t handshake;
    } u;
} proto_frame_t;

/* Why a frame was rejected: an error code, the frame type (0 when unknown) and the field index
 * (the order of the frame's table, PROTO_<FRAME>_<FIELD>_F; PROTO_NO_FIELD when none). */
typedef struct {
    uint8_t code;
    uint8_t frame;
    uint16_t field;
} proto_status_t;

/* Encode f as wire bytes: COBS(body) then one 0x00.  Returns PROTO_E_OK and sets *len, or
 * PROTO_E_RANGE (status names the field) / PROTO_E_TYPE / PROTO_E_NOSPACE. */
int proto_encode(const proto_frame_t *f, uint8_t *out, size_t cap, size_t *len, proto_status_t *st);

/* Decode one frame's COBS bytes (no delimiter; a trailing 0x00 is tolerated).  Returns
 * PROTO_E_OK, or the PROTO_E_* reason with st naming frame and field; f is then unspecified. */
int proto_decode(const uint8_t *wire, size_t len, proto_frame_t *f, proto_status_t *st);

/* Splitting a byte stream into frames at 0x00 (serial ports feed one byte at a time). */
typedef struct {
    uint8_t buf[PROTO_WIRE_MAX];
    size_t len;
    uint8_t dropping; /* the frame in progress outgrew buf: skip to the next delimiter */
} proto_rx_t;

void proto_rx_init(proto_rx_t *rx);

/* Push one byte.  Returns the length of a complete frame now in rx->buf (its COBS bytes, no
 * delimiter; valid until the next push), 0 while a frame is incomplete (or on an empty one), or
 * -1 at the delimiter of a frame that was longer than PROTO_WIRE_MAX and has been dropped. */
int proto_rx_push(proto_rx_t *rx, uint8_t byte);

/* Names for messages and logs (string literals in flash). */
const char *proto_error_name(int code);
const char *proto_frame_name(int type);
const char *proto_field_name(int type, int field);

/* A NEIGHBOUR_MSG payload.  m holds floats (PROTO_MSG_ENC_F32) or int16 (PROTO_MSG_ENC_Q16, x =
 * q / 2^frac); z, v_body, slot, q, placement, prop, blocked and shape only on layer 0. */
typedef struct {
    uint8_t encoding;
    uint8_t frac;
    uint8_t count;
    union {
        float f[PROTO_MSG_MAX_ELEMS];
        int16_t q[PROTO_MSG_MAX_ELEMS];
    } m;
    float z[PROTO_LATENT_DIM];
    float v_body[2];
    uint8_t slot;     /* the slot the sender holds now */
    float q[2];       /* that slot's point, metres */
    float placement[4]; /* the sender's placement estimate: origin x, y, x-axis cos, sin (its body frame) */
    uint8_t prop;     /* robot id it proposes a swap to, PROTO_NO_PROPOSAL: none */
    uint8_t blocked;  /* 1: the sender's safety layer keeps it from its point (placement.h) */
    uint8_t shape;    /* epoch of the shape the sender holds: no swap is judged across a switch */
} proto_msg_t;
#define PROTO_NO_PROPOSAL 0xFFu

/* Payload bytes of msg for `layer` into out (cap bytes): returns the length, or 0 when a field is
 * out of range or cap is too small (st says which). */
size_t proto_msg_encode(int layer, const proto_msg_t *msg, uint8_t *out, size_t cap, proto_status_t *st);
int proto_msg_decode(int layer, const uint8_t *payload, size_t len, proto_msg_t *msg, proto_status_t *st);

#endif /* PROTOCOL_H */
