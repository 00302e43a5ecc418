/* The wire codec of docs/protocol.md section 2: CRC-16/IBM-3740, COBS, frames, the receiver. */
#ifndef TRACKD_FW_CODEC_H
#define TRACKD_FW_CODEC_H

#include <stdint.h>

#define FW_PROTOCOL_VERSION 1
#define FW_HEADER 4
#define FW_MAX_PAYLOAD 48
#define FW_MAX_RAW 54     /* header + payload + CRC */
#define FW_MAX_ENCODED 55 /* a frame on the wire without its 0x00 */
#define FW_MAX_WIRE 56

uint16_t fw_crc16(const uint8_t *p, uint16_t n);

/* Encode n bytes; out needs n + n/254 + 1 bytes. Returns the encoded length (no delimiter). */
uint16_t fw_cobs_encode(const uint8_t *in, uint16_t n, uint8_t *out);

/* Decode one frame without its delimiter; out may be in (decoding works in place). Returns the
 * decoded length, or -1 if the data is not valid COBS or would exceed cap. */
int32_t fw_cobs_decode(const uint8_t *in, uint16_t n, uint8_t *out, uint16_t cap);

/* Build a whole wire frame into out (FW_MAX_WIRE bytes); returns its length with the 0x00. */
uint8_t fw_frame_encode(uint8_t msg_id, uint8_t seq, const uint8_t *payload, uint8_t len, uint8_t *out);

/* The byte-at-a-time receiver of section 2, steps 1-2. */
struct fw_rx {
    uint8_t buf[FW_MAX_ENCODED];
    uint8_t len;
    uint8_t skipping;
};

enum {
    FW_RX_NONE = 0,  /* byte stored, or an empty frame ignored */
    FW_RX_FRAME,     /* buf holds a raw frame of *raw_len bytes with a good length and CRC */
    FW_RX_OVERSIZE,  /* the frame grew past 55 bytes: skipping to the next 0x00 */
    FW_RX_BAD_COBS,
    FW_RX_BAD_LEN,
    FW_RX_BAD_CRC,
};

void fw_rx_reset(struct fw_rx *rx);
uint8_t fw_rx_byte(struct fw_rx *rx, uint8_t byte, uint8_t *raw_len);

static inline uint16_t fw_get16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static inline uint32_t fw_get32(const uint8_t *p) { return fw_get16(p) | ((uint32_t)fw_get16(p + 2) << 16); }
static inline void fw_put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void fw_put32(uint8_t *p, uint32_t v) { fw_put16(p, (uint16_t)v); fw_put16(p + 2, (uint16_t)(v >> 16)); }

#endif
