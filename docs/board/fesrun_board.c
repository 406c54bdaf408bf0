/* fesrun's sensor/motor board protocol: the framing (see fesrun_board.h). */
#include "fesrun_board.h"

uint16_t fesrun_crc16(const uint8_t *data, size_t n)
{
    uint16_t crc = 0xFFFFu;
    for (size_t i = 0; i < n; i++) {
        crc ^= (uint16_t)data[i] << 8;
        for (int bit = 0; bit < 8; bit++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

size_t fesrun_cobs_encode(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t code_at = 0, o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) {           /* a full block of 254 non-zero bytes */
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

long fesrun_cobs_decode(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || i + code > n)
            return -1;
        for (size_t k = 1; k < code; k++) {
            if (in[i + k] == 0)
                return -1;
            out[o++] = in[i + k];
        }
        i += code;
        if (code != 0xFF && i < n)
            out[o++] = 0;
    }
    return (long)o;
}

size_t fesrun_frame_encode(uint8_t type, uint16_t seq, const uint8_t *payload, size_t n, uint8_t *out)
{
    uint8_t packet[FESRUN_MAX_PACKET];
    size_t len = 3 + n + 2;
    if (len > FESRUN_MAX_PACKET)
        return 0;
    packet[0] = type;
    packet[1] = (uint8_t)(seq & 0xFF);
    packet[2] = (uint8_t)(seq >> 8);
    for (size_t i = 0; i < n; i++)
        packet[3 + i] = payload[i];
    uint16_t crc = fesrun_crc16(packet, 3 + n);
    packet[3 + n] = (uint8_t)(crc & 0xFF);
    packet[4 + n] = (uint8_t)(crc >> 8);
    size_t m = fesrun_cobs_encode(packet, len, out);
    out[m] = 0;
    return m + 1;
}

long fesrun_frame_decode(const uint8_t *frame, size_t n, uint8_t *type, uint16_t *seq, uint8_t *payload)
{
    uint8_t packet[FESRUN_MAX_FRAME];
    if (n > FESRUN_MAX_FRAME)
        return -4;
    long m = fesrun_cobs_decode(frame, n, packet);
    if (m < 0)
        return -1;
    if (m < 5)
        return -2;
    uint16_t crc = (uint16_t)(packet[m - 2] | (packet[m - 1] << 8));
    if (fesrun_crc16(packet, (size_t)m - 2) != crc)
        return -3;
    *type = packet[0];
    *seq = (uint16_t)(packet[1] | (packet[2] << 8));
    for (long i = 3; i < m - 2; i++)
        payload[i - 3] = packet[i];
    return m - 5;
}
