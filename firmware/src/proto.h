/*
 * The MCU side of docs/protocol.md: handshake, commands and their range checks, the 300 ms
 * dead-man, the 1 s session timeout, SafeStop, faults and the periodic reports. Sans-IO: bytes and
 * the time in ms go in, frames and actuator settings go out through hal.h.
 */
#ifndef TRACKD_FW_PROTO_H
#define TRACKD_FW_PROTO_H

#include <stdint.h>

#define FW_SCHEMA_HASH 0xA7622281UL
#ifndef FW_ID
#define FW_ID "trackd-fw 1.0" /* the AVR build appends its IMU (Makefile) */
#endif
#define FW_IMU_PERIOD_MS 33
#define FW_SONAR_PERIOD_MS 50
#define FW_HEARTBEAT_MS 200
#define FW_DEADMAN_MS 300
#define FW_SESSION_TIMEOUT_MS 1000
#define FW_SILENT_PERIODS 10

enum { FW_AWAITING_HELLO = 0, FW_RUNNING = 1, FW_DEADMAN_STOPPED = 2, FW_SAFE_STOPPED = 3 };
enum {
    FW_FAULT_DEADMAN = 1,
    FW_FAULT_BAD_COMMAND = 2,
    FW_FAULT_RX_OVERFLOW = 3,
    FW_FAULT_IMU = 4,
    FW_FAULT_SONAR = 5,
    FW_FAULT_ARM = 6,
    FW_FAULT_WATCHDOG_RESET = 7,
};

/* Reset to the power-up state (AWAITING_HELLO, counters zero, tx seq 0). */
void fw_init(uint32_t now);
/* One received byte. */
void fw_rx(uint8_t byte, uint32_t now);
/* The chip was reset by its watchdog (main.c, from MCUSR.WDRF): said once, as FaultReport 7 right
 * after the HelloAck of the first session since. Call after fw_init. */
void fw_watchdog_reset_seen(void);
/* Bytes were lost before the receiver saw them (RX ring full, UART overrun): fault code 3. */
void fw_rx_lost(uint32_t now);
/* Time passed: timeouts, the arm's trajectory, due reports. Call at least every 10 ms. */
void fw_poll(uint32_t now);

uint8_t fw_state(void);
uint16_t fw_faults(void);
int16_t fw_motor(uint8_t right);
/* The arm primitive running or last completed, -1 for none. */
int8_t fw_arm_primitive(void);

/* The TB6612FNG's 8-bit duty for a MotorCommand value: |v| * 255 / 1000, truncated. */
static inline uint8_t fw_pwm_duty(int16_t v)
{
    int32_t m = v < 0 ? -(int32_t)v : v;
    return (uint8_t)(m * 255 / 1000);
}

#endif
