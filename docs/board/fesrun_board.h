/* fesrun's sensor/motor board protocol: the framing, for a board's firmware (docs/board-protocol.md).
 *
 * A frame on the wire is COBS(type | seq (u16 LE) | payload | CRC-16 (u16 LE)) followed by 0x00.
 * CRC-16/CCITT-FALSE: polynomial 0x1021, initial 0xFFFF, no reflection, no final XOR.
 * Plain C99, no allocation: every buffer is the caller's. Tested on the host against fesrun's
 * Python codec (tests/devices/test_board_c_reference.py).
 */
#ifndef FESRUN_BOARD_H
#define FESRUN_BOARD_H

#include <stddef.h>
#include <stdint.h>

#define FESRUN_MAX_PACKET 254u                      /* bytes before COBS */
#define FESRUN_MAX_FRAME (FESRUN_MAX_PACKET + 2u)   /* COBS adds at most one code byte per 254, plus the first */

/* CRC-16/CCITT-FALSE of n bytes. */
uint16_t fesrun_crc16(const uint8_t *data, size_t n);

/* COBS-encode n bytes into out (room for n + n / 254 + 1 bytes); returns the encoded length. No delimiter. */
size_t fesrun_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);

/* COBS-decode n bytes (without the delimiter) into out (room for n bytes); returns the decoded length,
 * or -1 for a code byte that overruns the frame or a 0x00 inside it. */
long fesrun_cobs_decode(const uint8_t *in, size_t n, uint8_t *out);

/* Encode a packet into out (room for FESRUN_MAX_FRAME + 1 bytes), delimiter included; returns its length,
 * or 0 if the packet would be longer than FESRUN_MAX_PACKET. */
size_t fesrun_frame_encode(uint8_t type, uint16_t seq, const uint8_t *payload, size_t n, uint8_t *out);

/* Decode a frame (without its delimiter): returns the payload length, or
 * -1 bad COBS, -2 shorter than type + seq + CRC, -3 CRC mismatch, -4 too long. */
long fesrun_frame_decode(const uint8_t *frame, size_t n, uint8_t *type, uint16_t *seq, uint8_t *payload);

#endif
