#include "proto.h"

#include "arm.h"
#include "codec.h"
#include "hal.h"
#include "stats.h"

volatile struct fw_stats fw_stats;

#define BIT(code) ((uint16_t)(1u << ((code) - 1)))

static struct fw_rx rx;
static uint8_t state, beat_state;
static uint16_t faults, beat_faults;
static uint8_t tx_seq;
static int16_t motor_left, motor_right;
static int8_t primitive;
static uint8_t imu_misses, sonar_misses;
static uint8_t wdt_unreported; /* a watchdog reset no session has heard of yet */
static uint32_t last_command, last_rx, safe_stopped_at, next_imu, next_sonar, next_beat;

/* Signed differences: millis() wraps after 49.7 days, and a time before the last event (a host
 * test stepping back) is "not yet" rather than "four billion ms later". */
static uint8_t due(uint32_t now, uint32_t deadline) { return (int32_t)(now - deadline) >= 0; }
static uint8_t elapsed(uint32_t now, uint32_t since, uint16_t ms) { return (int32_t)(now - since) >= (int32_t)ms; }

static uint32_t saturating_add(uint32_t a, uint32_t b) { return a + b < a ? 0xFFFFFFFFUL : a + b; }

uint16_t fw_rx_errors(void)
{
    uint32_t n = fw_stats.frames_oversize;
    n = saturating_add(n, fw_stats.frames_bad_cobs);
    n = saturating_add(n, fw_stats.frames_bad_len);
    n = saturating_add(n, fw_stats.frames_bad_crc);
    n = saturating_add(n, fw_stats.frames_bad_version);
    n = saturating_add(n, fw_stats.frames_unknown);
    n = saturating_add(n, fw_stats.frames_bad_size);
    n = saturating_add(n, fw_stats.frames_wrong_dir);
    return n > 0xFFFF ? 0xFFFF : (uint16_t)n;
}

static void send(uint8_t msg_id, const uint8_t *payload, uint8_t len)
{
    uint8_t wire[FW_MAX_WIRE];
    uint8_t n = fw_frame_encode(msg_id, tx_seq++, payload, len, wire);
    hal_tx(wire, n);
}

static void heartbeat(uint32_t now)
{
    uint8_t p[9];
    fw_put32(p, now);
    p[4] = state;
    fw_put16(p + 5, faults);
    fw_put16(p + 7, fw_rx_errors());
    send(0x84, p, sizeof p);
    beat_state = state;
    beat_faults = faults;
    next_beat = now + FW_HEARTBEAT_MS;
}

/* A change of state or faults is said at once, the end of a session (state 0) included; nothing
 * is said while no session is open. */
static void report_changes(uint32_t now)
{
    if ((state != beat_state || faults != beat_faults) &&
        !(state == FW_AWAITING_HELLO && beat_state == FW_AWAITING_HELLO))
        heartbeat(now);
}

static void raise_fault(uint8_t code, uint32_t detail, uint32_t now)
{
    /* Code 2 is reported for every rejected command; the others when their bit sets. */
    if (code != FW_FAULT_BAD_COMMAND && (faults & BIT(code)))
        return;
    faults |= BIT(code);
    uint8_t p[7];
    fw_put32(p, now);
    p[4] = code;
    fw_put16(p + 5, detail > 0xFFFF ? 0xFFFF : (uint16_t)detail);
    send(0x85, p, sizeof p);
}

static void stop(uint32_t now)
{
    motor_left = motor_right = 0;
    hal_motors(0, 0);
    /* An interrupted primitive counts as neither running nor completed: the next command for it
     * starts it again from where the arm holds. */
    arm_hold(now);
    primitive = -1;
}

void fw_init(uint32_t now)
{
    uint32_t wdt = fw_stats.wdt_resets;
    volatile uint8_t *s = (volatile uint8_t *)&fw_stats;
    for (uint16_t i = 0; i < sizeof fw_stats; i++)
        s[i] = 0;
    fw_stats.wdt_resets = wdt;
    fw_rx_reset(&rx);
    state = beat_state = FW_AWAITING_HELLO;
    faults = beat_faults = 0;
    tx_seq = 0;
    primitive = -1;
    imu_misses = sonar_misses = 0;
    wdt_unreported = 0;
    last_command = last_rx = safe_stopped_at = next_imu = next_sonar = next_beat = now;
    motor_left = motor_right = 0;
    hal_motors(0, 0);
    arm_init();
}

static void on_hello(const uint8_t *p, uint32_t now)
{
    uint8_t result = p[0] != FW_PROTOCOL_VERSION ? 1 : fw_get32(p + 1) != FW_SCHEMA_HASH ? 2 : 0;
    uint8_t in_session = state != FW_AWAITING_HELLO;
    uint8_t tripped = state == FW_DEADMAN_STOPPED;
    /* A Hello always starts over from standstill; a refused one ends the session. */
    stop(now);
    state = FW_AWAITING_HELLO;
    uint8_t ack[10 + sizeof FW_ID - 1];
    ack[0] = FW_PROTOCOL_VERSION;
    fw_put32(ack + 1, FW_SCHEMA_HASH);
    ack[5] = result;
    fw_put16(ack + 6, FW_IMU_PERIOD_MS);
    fw_put16(ack + 8, FW_SONAR_PERIOD_MS);
    for (uint8_t i = 0; i < sizeof FW_ID - 1; i++)
        ack[10 + i] = (uint8_t)FW_ID[i];
    send(0x81, ack, sizeof ack);
    if (result != 0)
        return;
    fw_stats.sessions++;
    faults &= (uint16_t)~BIT(FW_FAULT_BAD_COMMAND);
    if (!in_session) {
        /* A Hello never feeds the dead-man: the timer starts with the session, and a Hello
         * within a session leaves it (and a tripped dead-man) as it was. */
        last_command = now;
        faults &= (uint16_t)~(BIT(FW_FAULT_DEADMAN) | BIT(FW_FAULT_WATCHDOG_RESET));
        tripped = 0;
        if (wdt_unreported) {
            /* The first session since a watchdog reset hears of it, once: the count since
             * power-on, saturated at 65535. */
            wdt_unreported = 0;
            raise_fault(FW_FAULT_WATCHDOG_RESET, fw_stats.wdt_resets, now);
        }
    }
    state = tripped ? FW_DEADMAN_STOPPED : FW_RUNNING;
    next_imu = now + FW_IMU_PERIOD_MS;
    next_sonar = now + FW_SONAR_PERIOD_MS;
    next_beat = now;
    uint16_t mm;
    uint32_t t;
    (void)hal_sonar_cycle(now, &mm, &t); /* fire the session's first ping; an old outcome is stale */
}

static uint8_t in_range(uint8_t id, const uint8_t *p)
{
    switch (id) {
    case 0x02: {
        int16_t l = (int16_t)fw_get16(p), r = (int16_t)fw_get16(p + 2);
        return l >= -1000 && l <= 1000 && r >= -1000 && r <= 1000;
    }
    case 0x03:
        return p[0] < ARM_PRIMITIVES;
    case 0x04: {
        for (uint8_t j = 0; j < ARM_JOINTS; j++)
            if (fw_get16(p + 2 * j) > ARM_MAX_TENTHS)
                return 0;
        uint16_t ms = fw_get16(p + 12);
        return ms >= 1 && ms <= 60000;
    }
    default:
        return 1;
    }
}

static void on_command(uint8_t id, const uint8_t *p, uint32_t now)
{
    if (!in_range(id, p)) {
        fw_stats.commands_rejected++;
        raise_fault(FW_FAULT_BAD_COMMAND, id, now);
        return;
    }
    if (id == 0x06)
        return; /* HostHeartbeat keeps the session open, never the motors running */
    last_command = now;
    faults &= (uint16_t)~(BIT(FW_FAULT_DEADMAN) | BIT(FW_FAULT_BAD_COMMAND) | BIT(FW_FAULT_WATCHDOG_RESET));
    uint8_t was_safe_stopped = state == FW_SAFE_STOPPED;
    state = FW_RUNNING;
    switch (id) {
    case 0x02:
        motor_left = (int16_t)fw_get16(p);
        motor_right = (int16_t)fw_get16(p + 2);
        hal_motors(motor_left, motor_right);
        break;
    case 0x03:
        /* The host repeats the current primitive every tick: a repeat does not restart it. */
        if (primitive != (int8_t)p[0]) {
            primitive = (int8_t)p[0];
            arm_start_primitive(p[0], now);
        }
        break;
    case 0x04: {
        uint16_t target[ARM_JOINTS];
        for (uint8_t j = 0; j < ARM_JOINTS; j++)
            target[j] = fw_get16(p + 2 * j);
        arm_move(target, fw_get16(p + 12), now);
        primitive = -1; /* moved away from any primitive's pose */
        break;
    }
    case 0x05: {
        stop(now);
        state = FW_SAFE_STOPPED;
        if (!was_safe_stopped)
            safe_stopped_at = now;
        /* Every SafeStop is answered; t_ms is when the motors stopped, not the repeat. */
        uint8_t ack[5];
        ack[0] = p[0];
        fw_put32(ack + 1, safe_stopped_at);
        send(0x86, ack, sizeof ack);
        break;
    }
    }
}

/* Payload size of each message id; 0xFF unknown or reserved. HelloAck's minimum is 10. */
static uint8_t expected_size(uint8_t id)
{
    switch (id) {
    case 0x01: return 5;
    case 0x02: return 4;
    case 0x03: return 1;
    case 0x04: return 14;
    case 0x05: return 1;
    case 0x06: return 4;
    case 0x81: return 10;
    case 0x82: return 10;
    case 0x83: return 6;
    case 0x84: return 9;
    case 0x85: return 7;
    case 0x86: return 5;
    default: return 0xFF;
    }
}

static void on_frame(const uint8_t *raw, uint32_t now)
{
    uint8_t version = raw[0], id = raw[1], len = raw[3];
    if (version != FW_PROTOCOL_VERSION && id != 0x01 && id != 0x81) {
        fw_stats.frames_bad_version++;
        return;
    }
    uint8_t size = expected_size(id);
    if (size == 0xFF) {
        fw_stats.frames_unknown++;
        return;
    }
    if (id == 0x81 ? len < size : len != size) {
        fw_stats.frames_bad_size++;
        return;
    }
    if (id & 0x80) {
        fw_stats.frames_wrong_dir++; /* an echoing link must not look like a live peer */
        return;
    }
    fw_stats.frames_ok++;
    last_rx = now;
    faults &= (uint16_t)~BIT(FW_FAULT_RX_OVERFLOW);
    if (id == 0x01)
        on_hello(raw + FW_HEADER, now);
    else if (state != FW_AWAITING_HELLO)
        on_command(id, raw + FW_HEADER, now);
    else
        fw_stats.frames_ignored++;
}

void fw_rx(uint8_t byte, uint32_t now)
{
    uint8_t n = 0;
    switch (fw_rx_byte(&rx, byte, &n)) {
    case FW_RX_NONE:
        return;
    case FW_RX_FRAME:
        on_frame(rx.buf, now);
        break;
    case FW_RX_OVERSIZE:
        fw_stats.frames_oversize++;
        if (state != FW_AWAITING_HELLO)
            raise_fault(FW_FAULT_RX_OVERFLOW, 0, now);
        break;
    case FW_RX_BAD_COBS:
        fw_stats.frames_bad_cobs++;
        break;
    case FW_RX_BAD_LEN:
        fw_stats.frames_bad_len++;
        break;
    default:
        fw_stats.frames_bad_crc++;
        break;
    }
    report_changes(now);
}

void fw_watchdog_reset_seen(void) { wdt_unreported = 1; }

void fw_rx_lost(uint32_t now)
{
    if (state != FW_AWAITING_HELLO) {
        raise_fault(FW_FAULT_RX_OVERFLOW, 0, now);
        report_changes(now);
    }
}

static uint32_t next_deadline(uint32_t deadline, uint16_t period, uint32_t now)
{
    /* Absolute deadlines keep the rate exact; after a long pause the missed samples are skipped. */
    deadline += period;
    return due(now, deadline) ? now + period : deadline;
}

static void reports(uint32_t now)
{
    if (due(now, next_imu)) {
        int16_t yaw, pitch, roll;
        if (hal_imu_read(&yaw, &pitch, &roll)) {
            faults &= (uint16_t)~BIT(FW_FAULT_IMU);
            imu_misses = 0;
            uint8_t p[10];
            fw_put32(p, now);
            fw_put16(p + 4, (uint16_t)yaw);
            fw_put16(p + 6, (uint16_t)pitch);
            fw_put16(p + 8, (uint16_t)roll);
            send(0x82, p, sizeof p);
        } else if (imu_misses < 0xFF && ++imu_misses == FW_SILENT_PERIODS) {
            raise_fault(FW_FAULT_IMU, 0, now);
        }
        next_imu = next_deadline(next_imu, FW_IMU_PERIOD_MS, now);
    }
    if (due(now, next_sonar)) {
        uint16_t mm = 0xFFFF;
        uint32_t t = now;
        uint8_t outcome = hal_sonar_cycle(now, &mm, &t);
        if (outcome == HAL_SONAR_ANSWER) {
            faults &= (uint16_t)~BIT(FW_FAULT_SONAR);
            sonar_misses = 0;
            uint8_t p[6];
            fw_put32(p, t);
            fw_put16(p + 4, mm);
            send(0x83, p, sizeof p);
        } else if (outcome == HAL_SONAR_SILENT && sonar_misses < 0xFF && ++sonar_misses == FW_SILENT_PERIODS) {
            raise_fault(FW_FAULT_SONAR, 0, now);
        }
        next_sonar = next_deadline(next_sonar, FW_SONAR_PERIOD_MS, now);
    }
    if (due(now, next_beat))
        heartbeat(now);
}

void fw_poll(uint32_t now)
{
    if (state != FW_AWAITING_HELLO && elapsed(now, last_rx, FW_SESSION_TIMEOUT_MS)) {
        stop(now);
        state = FW_AWAITING_HELLO;
        report_changes(now); /* the one Heartbeat of state 0 */
        return;
    }
    if (state == FW_RUNNING && elapsed(now, last_command, FW_DEADMAN_MS)) {
        stop(now);
        state = FW_DEADMAN_STOPPED;
        raise_fault(FW_FAULT_DEADMAN, now - last_command, now);
    }
    arm_update(now);
    if (state != FW_AWAITING_HELLO) {
        if (!arm_ok())
            raise_fault(FW_FAULT_ARM, 0, now);
        else
            faults &= (uint16_t)~BIT(FW_FAULT_ARM);
        reports(now);
    }
    report_changes(now);
}

uint8_t fw_state(void) { return state; }
uint16_t fw_faults(void) { return faults; }
int16_t fw_motor(uint8_t right) { return right ? motor_right : motor_left; }
int8_t fw_arm_primitive(void) { return primitive; }
