/*
 * host_protocol.c - host-only harness for tests/test_protocol.py (never built for a board).
 * Python hands wire bytes in; the firmware codec decodes them and encodes the result again, so a
 * byte-for-byte equal answer shows the C decoder and encoder both agree with the Python codec.
 */
#include "protocol.h"

/* st_out: code, frame, field low byte, field high byte. */
static void status_out(const proto_status_t *st, uint8_t st_out[4])
{
    st_out[0] = st->code;
    st_out[1] = st->frame;
    st_out[2] = (uint8_t)st->field;
    st_out[3] = (uint8_t)(st->field >> 8);
}

int host_frame_roundtrip(const uint8_t *wire, size_t len, uint8_t *out, size_t cap, size_t *out_len,
                         uint8_t st_out[4])
{
    proto_frame_t f;
    proto_status_t st;
    int rc = proto_decode(wire, len, &f, &st);
    if (rc == PROTO_E_OK) {
        rc = proto_encode(&f, out, cap, out_len, &st);
    }
    status_out(&st, st_out);
    return rc;
}

int host_msg_roundtrip(int layer, const uint8_t *payload, size_t len, uint8_t *out, size_t cap,
                       size_t *out_len, uint8_t st_out[4])
{
    proto_msg_t m;
    proto_status_t st;
    int rc = proto_msg_decode(layer, payload, len, &m, &st);
    if (rc == PROTO_E_OK) {
        *out_len = proto_msg_encode(layer, &m, out, cap, &st);
        rc = st.code;
    }
    status_out(&st, st_out);
    return rc;
}

const char *host_error_name(int code) { return proto_error_name(code); }
const char *host_frame_name(int type) { return proto_frame_name(type); }
const char *host_field_name(int type, int field) { return proto_field_name(type, field); }
int host_wire_max(void) { return PROTO_WIRE_MAX; }

/* Split a byte stream: frame lengths (-1 for a dropped oversize frame) into lens, the frames'
 * bytes back to back into out; returns how many results. */
int host_rx_split(const uint8_t *stream, size_t len, int *lens, int max_results, uint8_t *out)
{
    proto_rx_t rx;
    size_t i, o = 0;
    int n = 0;
    proto_rx_init(&rx);
    for (i = 0; i < len && n < max_results; ++i) {
        int r = proto_rx_push(&rx, stream[i]);
        if (r != 0) {
            lens[n++] = r;
        }
        if (r > 0) {
            size_t k;
            for (k = 0; k < (size_t)r; ++k) {
                out[o++] = rx.buf[k];
            }
        }
    }
    return n;
}
