/*
 * cobs.h - Consistent Overhead Byte Stuffing: the encoded form holds no 0x00, so a single 0x00
 * on the serial line ends a frame and a receiver resynchronises at the next one after any noise.
 */
#ifndef COBS_H
#define COBS_H

#include <stddef.h>
#include <stdint.h>

/* Worst-case encoded length of n bytes (without the delimiter). */
#define COBS_MAX_ENCODED(n) ((n) + (n) / 254u + 1u)

/* Encode len bytes into out (cap bytes); returns the encoded length, or 0 if cap is too small. */
size_t cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);

/* Decode one frame (no delimiter); returns 0 and sets *out_len, or -1 on a bad encoding
 * (a zero byte, or a code running past the end), or -2 when cap is too small. */
int cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap, size_t *out_len);

#endif /* COBS_H */
