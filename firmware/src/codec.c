#include "codec.h"

uint16_t fw_crc16(const uint8_t *p, uint16_t n)
{
    uint16_t crc = 0xFFFF;
    while (n--) {
        crc ^= (uint16_t)(*p++) << 8;
        for (uint8_t i = 0; i < 8; i++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

uint16_t fw_cobs_encode(const uint8_t *in, uint16_t n, uint8_t *out)
{
    uint16_t code_at = 0, o = 1;
    uint8_t code = 1;
    for (uint16_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                /* Canonical form: data ending in a full 254-byte piece gets no empty piece. */
                if (i + 1 == n)
                    return o;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

int32_t fw_cobs_decode(const uint8_t *in, uint16_t n, uint8_t *out, uint16_t cap)
{
    uint16_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || (uint32_t)i + code > n)
            return -1;
        /* in place is safe: the output never overtakes the input (o <= i) */
        for (uint8_t k = 1; k < code; k++) {
            uint8_t b = in[i + k];
            if (b == 0 || o >= cap)
                return -1;
            out[o++] = b;
        }
        i = (uint16_t)(i + code);
        if (code != 0xFF && i < n) {
            if (o >= cap)
                return -1;
            out[o++] = 0;
        }
    }
    return o;
}

uint8_t fw_frame_encode(uint8_t msg_id, uint8_t seq, const uint8_t *payload, uint8_t len, uint8_t *out)
{
    uint8_t raw[FW_MAX_RAW];
    if (len > FW_MAX_PAYLOAD)
        len = FW_MAX_PAYLOAD;
    raw[0] = FW_PROTOCOL_VERSION;
    raw[1] = msg_id;
    raw[2] = seq;
    raw[3] = len;
    for (uint8_t i = 0; i < len; i++)
        raw[FW_HEADER + i] = payload[i];
    fw_put16(raw + FW_HEADER + len, fw_crc16(raw, (uint16_t)(FW_HEADER + len)));
    uint8_t n = (uint8_t)fw_cobs_encode(raw, (uint16_t)(FW_HEADER + len + 2), out);
    out[n++] = 0;
    return n;
}

void fw_rx_reset(struct fw_rx *rx)
{
    rx->len = 0;
    rx->skipping = 0;
}

uint8_t fw_rx_byte(struct fw_rx *rx, uint8_t byte, uint8_t *raw_len)
{
    if (byte != 0) {
        if (rx->skipping)
            return FW_RX_NONE;
        if (rx->len == FW_MAX_ENCODED) {
            /* A 56th non-zero byte: garbage; the rest up to the next 0x00 goes with it. */
            rx->len = 0;
            rx->skipping = 1;
            return FW_RX_OVERSIZE;
        }
        rx->buf[rx->len++] = byte;
        return FW_RX_NONE;
    }
    uint8_t n = rx->len;
    uint8_t was_skipping = rx->skipping;
    fw_rx_reset(rx);
    if (was_skipping || n == 0)
        return FW_RX_NONE;
    int32_t size = fw_cobs_decode(rx->buf, n, rx->buf, FW_MAX_ENCODED);
    if (size < 0)
        return FW_RX_BAD_COBS;
    if (size < FW_HEADER + 2 || rx->buf[3] != size - FW_HEADER - 2)
        return FW_RX_BAD_LEN;
    if (fw_crc16(rx->buf, (uint16_t)(size - 2)) != fw_get16(rx->buf + size - 2))
        return FW_RX_BAD_CRC;
    *raw_len = (uint8_t)size;
    return FW_RX_FRAME;
}
