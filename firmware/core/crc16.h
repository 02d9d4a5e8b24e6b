/* crc16.h - CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xor-out). */
#ifndef CRC16_H
#define CRC16_H

#include <stddef.h>
#include <stdint.h>

/* "123456789" -> 0x29B1.  Nibble-at-a-time with a 16-entry table (32 bytes of flash). */
uint16_t crc16_ccitt_false(const uint8_t *data, size_t len);

#endif /* CRC16_H */
