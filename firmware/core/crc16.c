#include "crc16.h"

/* crc of a 4-bit value in the top nibble, shifted through the polynomial: two lookups a byte
 * instead of eight shift-and-test steps.  32 bytes of table took an 8-neighbour RP2040 board tick
 * from 841,421 to 781,149 cycles (rp2040js, bench/firmware.py): every frame in and out is CRC'd. */
static const uint16_t nibble[16] = {0x0000u, 0x1021u, 0x2042u, 0x3063u, 0x4084u, 0x50A5u, 0x60C6u, 0x70E7u,
                                    0x8108u, 0x9129u, 0xA14Au, 0xB16Bu, 0xC18Cu, 0xD1ADu, 0xE1CEu, 0xF1EFu};

uint16_t crc16_ccitt_false(const uint8_t *data, size_t len)
{
    uint16_t crc = 0xFFFFu;
    size_t i;
    for (i = 0; i < len; ++i) {
        crc = (uint16_t)((crc << 4) ^ nibble[(crc >> 12) ^ (data[i] >> 4)]);
        crc = (uint16_t)((crc << 4) ^ nibble[(crc >> 12) ^ (data[i] & 0x0Fu)]);
    }
    return crc;
}
