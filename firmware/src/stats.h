/*
 * The firmware's counters, one struct the emulation rig and a debugger can read by symbol
 * (`fw_stats`). Every frame the receiver ends is counted exactly once: in frames_ok when it is
 * valid (docs/protocol.md section 2, steps 1-5), otherwise in the one frames_* counter that names
 * the reason it was discarded. Heartbeat.rx_errors is the sum of the discard counters (saturated
 * at 65535). Counters are 32-bit so that a long fuzz run does not wrap them.
 */
#ifndef TRACKD_FW_STATS_H
#define TRACKD_FW_STATS_H

#include <stdint.h>

struct fw_stats {
    uint32_t frames_ok;          /* valid frames (any message for the MCU, in any state) */
    /* Discarded frames, one reason each, in the order the receiver checks them: */
    uint32_t frames_oversize;    /* grew past 55 bytes before its 0x00 (step 1) */
    uint32_t frames_bad_cobs;    /* COBS decoding failed (step 2) */
    uint32_t frames_bad_len;     /* decoded under 6 bytes, or `length` != decoded size - 6 */
    uint32_t frames_bad_crc;     /* CRC-16/IBM-3740 mismatch */
    uint32_t frames_bad_version; /* header version != 1 on a message other than Hello/HelloAck */
    uint32_t frames_unknown;     /* unknown or reserved msg_id (step 4) */
    uint32_t frames_bad_size;    /* payload length differs from its message's */
    uint32_t frames_wrong_dir;   /* an MCU -> host message arriving at the MCU */
    /* Not discards: */
    uint32_t frames_ignored;     /* valid commands ignored in AWAITING_HELLO */
    uint32_t commands_rejected;  /* valid commands with a value out of range (FaultReport 2) */
    uint32_t bytes_dropped;      /* received bytes lost because the RX ring was full */
    uint32_t uart_overruns;      /* bytes lost in the UART itself (its DOR flag) */
    uint32_t tx_dropped;         /* frames not sent because the TX ring stayed full */
    uint32_t sessions;           /* Hellos accepted */
    uint32_t wdt_resets;         /* watchdog resets since power-on (kept across resets) */
};

extern volatile struct fw_stats fw_stats;

/* Heartbeat.rx_errors: every discarded frame since reset, saturated at 65535. */
uint16_t fw_rx_errors(void);

#endif
