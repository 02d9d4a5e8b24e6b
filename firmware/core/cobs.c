#include "cobs.h"

size_t cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap)
{
    size_t code_at = 0, o = 1, i;
    uint8_t code = 1;
    if (cap < 1) {
        return 0;
    }
    for (i = 0; i < len; ++i) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
            if (code_at >= cap) {
                return 0;
            }
        } else {
            if (o >= cap) {
                return 0;
            }
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
                if (code_at >= cap) {
                    return 0;
                }
            }
        }
    }
    out[code_at] = code;
    return o;
}

int cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap, size_t *out_len)
{
    size_t i = 0, o = 0, k;
    while (i < len) {
        uint8_t code = in[i];
        if (code == 0 || (size_t)code > len - i) {
            return -1;
        }
        for (k = 1; k < code; ++k) {
            if (in[i + k] == 0) {
                return -1;
            }
            if (o >= cap) {
                return -2;
            }
            out[o++] = in[i + k];
        }
        i += code;
        if (code != 0xFF && i < len) {
            if (o >= cap) {
                return -2;
            }
            out[o++] = 0;
        }
    }
    *out_len = o;
    return 0;
}
