/*
 * A minimal MCU peer written from docs/protocol.md alone, in the style of AVR firmware: fixed
 * buffers, no allocation, a polled main loop. It serves on a pseudo-terminal (printing the
 * slave's path) instead of a UART, and reports constant sensor values:
 *   yaw -12.34 deg, pitch 1.00 deg, roll 0.00 deg; sonar 456 mm.
 * It exits when stdin closes. tests/protocol/test_c_peer.py runs trackd's host link against it.
 */
#define _DEFAULT_SOURCE
#define _XOPEN_SOURCE 600
#include <fcntl.h>
#include <poll.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#define SCHEMA_HASH 0xA7622281UL
#define MAX_ENCODED 55 /* largest frame without its delimiter */
#define IMU_PERIOD 33
#define SONAR_PERIOD 50

enum { AWAITING_HELLO = 0, RUNNING = 1, DEADMAN_STOPPED = 2, SAFE_STOPPED = 3 };

static int port = -1;
static uint8_t rx[MAX_ENCODED];
static uint8_t rx_len = 0, rx_skipping = 0;
static uint8_t tx_seq = 0;
static uint8_t state = AWAITING_HELLO, beat_state = AWAITING_HELLO;
static uint16_t faults = 0, beat_faults = 0, rx_errors = 0;
static int16_t motor_left = 0, motor_right = 0, pwm_left = 0, pwm_right = 0;
static int16_t arm_primitive = -1; /* running or last completed; -1 none */
static uint8_t rx_overflowed = 0;
static uint32_t last_command = 0, last_rx = 0, safe_stopped_at = 0, next_imu = 0, next_sonar = 0, next_beat = 0;

static uint32_t millis(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint32_t)(ts.tv_sec * 1000u + ts.tv_nsec / 1000000u);
}

static uint16_t crc16_ibm3740(const uint8_t *p, uint8_t n) {
    uint16_t crc = 0xFFFF;
    while (n--) {
        crc ^= (uint16_t)(*p++) << 8;
        for (uint8_t i = 0; i < 8; i++)
            crc = (crc & 0x8000) ? (crc << 1) ^ 0x1021 : (crc << 1);
    }
    return crc;
}

static void put16(uint8_t *p, uint16_t v) { p[0] = v & 0xFF; p[1] = v >> 8; }
static void put32(uint8_t *p, uint32_t v) { put16(p, v & 0xFFFF); put16(p + 2, v >> 16); }
static uint16_t get16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static uint32_t get32(const uint8_t *p) { return get16(p) | ((uint32_t)get16(p + 2) << 16); }

static void send(uint8_t msg_id, const uint8_t *payload, uint8_t len) {
    uint8_t raw[54], out[56];
    raw[0] = 1; raw[1] = msg_id; raw[2] = tx_seq++; raw[3] = len;
    memcpy(raw + 4, payload, len);
    put16(raw + 4 + len, crc16_ibm3740(raw, 4 + len));
    uint8_t n = 6 + len, o = 1, code_at = 0, code = 1;
    for (uint8_t i = 0; i < n; i++) {
        if (raw[i] == 0) { out[code_at] = code; code_at = o++; code = 1; }
        else { out[o++] = raw[i]; code++; }
    }
    out[code_at] = code;
    out[o++] = 0;
    if (write(port, out, o) < 0) { /* nobody listening: lost, like a UART */ }
}

static void stop_motors(void) { motor_left = motor_right = pwm_left = pwm_right = 0; arm_primitive = -1; }

/* The product reaches 255000: a 16-bit int overflows, so 32 bits; C truncates toward zero. */
static int16_t pwm(int16_t value) { return (int16_t)((int32_t)value * 255 / 1000); }

static void count_error(void) { if (rx_errors < 0xFFFF) rx_errors++; }

static void heartbeat(uint32_t now) {
    uint8_t p[9];
    put32(p, now); p[4] = state; put16(p + 5, faults); put16(p + 7, rx_errors);
    send(0x84, p, 9);
    beat_state = state; beat_faults = faults;
    next_beat = now + 200;
}

/* A change of state or faults is said at once, the end of a session included (state 0). */
static void report_changes(uint32_t now) {
    if ((state != beat_state || faults != beat_faults) && !(state == AWAITING_HELLO && beat_state == AWAITING_HELLO))
        heartbeat(now);
}

static void fault(uint8_t code, uint16_t detail, uint32_t now) {
    uint8_t p[7];
    uint16_t bit = 1u << (code - 1);
    if (code != 2 && (faults & bit)) return; /* reported when the bit sets; code 2 every time */
    faults |= bit;
    put32(p, now); p[4] = code; put16(p + 5, detail);
    send(0x85, p, 7);
}

static void command_accepted(uint32_t now) {
    last_command = now;
    faults &= ~((1u << 0) | (1u << 1));
    state = RUNNING;
}

static uint8_t expected_length(uint8_t id) {
    switch (id) {
    case 0x01: return 5;  case 0x02: return 4; case 0x03: return 1;
    case 0x04: return 14; case 0x05: return 1; case 0x06: return 4;
    default: return 0xFF; /* unknown, reserved (0x00, 0x80) or MCU -> host: discarded */
    }
}

static void handle(const uint8_t *raw, uint8_t n, uint32_t now) {
    uint8_t version = raw[0], id = raw[1], len = raw[3];
    const uint8_t *p = raw + 4;
    if ((version != 1 && id != 0x01) || expected_length(id) != len) { count_error(); return; }
    /* Valid (section 2): it keeps the session open, and ends an RX-overflow fault. */
    last_rx = now;
    faults &= ~(1u << 2);
    if (id == 0x01) {
        uint8_t ack[10 + 8];
        uint8_t result = p[0] != 1 ? 1 : get32(p + 1) != SCHEMA_HASH ? 2 : 0;
        uint8_t in_session = state != AWAITING_HELLO, tripped = state == DEADMAN_STOPPED;
        stop_motors();
        state = AWAITING_HELLO;
        ack[0] = 1; put32(ack + 1, SCHEMA_HASH); ack[5] = result;
        put16(ack + 6, IMU_PERIOD); put16(ack + 8, SONAR_PERIOD);
        memcpy(ack + 10, "c-peer 1", 8);
        send(0x81, ack, 18);
        if (result == 0) {
            faults &= ~(1u << 1);
            if (!in_session) { last_command = now; faults &= ~1u; tripped = 0; } /* a Hello never feeds the dead-man */
            state = tripped ? DEADMAN_STOPPED : RUNNING;
            next_imu = now + IMU_PERIOD; next_sonar = now + SONAR_PERIOD; next_beat = now;
        }
        return;
    }
    if (state == AWAITING_HELLO) return;
    if (id == 0x02) {
        int16_t l = (int16_t)get16(p), r = (int16_t)get16(p + 2);
        if (l < -1000 || l > 1000 || r < -1000 || r > 1000) { fault(2, id, now); return; }
        command_accepted(now);
        motor_left = l; motor_right = r;
        pwm_left = pwm(l); pwm_right = pwm(r);
    } else if (id == 0x03) {
        if (p[0] > 4) { fault(2, id, now); return; }
        command_accepted(now);
        if (arm_primitive != p[0]) arm_primitive = p[0]; /* start it; a repeat does not restart */
    } else if (id == 0x05) {
        uint8_t ack[5];
        if (state != SAFE_STOPPED) safe_stopped_at = now;
        stop_motors();
        command_accepted(now);
        state = SAFE_STOPPED;
        ack[0] = p[0]; put32(ack + 1, safe_stopped_at); /* when the motors stopped, not the repeat */
        send(0x86, ack, 5);
    } else if (id == 0x06) {
        /* keeps the session open only */
    } else if (id == 0x04) {
        for (uint8_t j = 0; j < 6; j++)
            if (get16(p + 2 * j) > 1800) { fault(2, id, now); return; }
        if (get16(p + 12) < 1 || get16(p + 12) > 60000) { fault(2, id, now); return; }
        command_accepted(now);
        arm_primitive = -1; /* moved away from any primitive's pose */
    }
    (void)n;
}

static void frame_end(uint32_t now) {
    uint8_t raw[MAX_ENCODED];
    uint8_t n = 0, i = 0;
    while (i < rx_len) {
        uint8_t code = rx[i];
        if (code == 0 || i + code > rx_len) { count_error(); return; }
        memcpy(raw + n, rx + i + 1, code - 1);
        n += code - 1;
        i += code;
        if (code != 0xFF && i < rx_len) raw[n++] = 0;
    }
    if (n < 6 || raw[3] != n - 6 || crc16_ibm3740(raw, n - 2) != get16(raw + n - 2)) { count_error(); return; }
    handle(raw, n, now);
}

static void receive(uint8_t byte, uint32_t now) {
    if (byte == 0) {
        if (!rx_skipping && rx_len) frame_end(now);
        rx_len = 0; rx_skipping = 0;
    } else if (!rx_skipping) {
        if (rx_len == MAX_ENCODED) { rx_skipping = 1; count_error(); rx_len = 0; rx_overflowed = 1; }
        else rx[rx_len++] = byte;
    }
}

int main(void) {
    port = posix_openpt(O_RDWR | O_NOCTTY);
    if (port < 0 || grantpt(port) || unlockpt(port)) { perror("pty"); return 1; }
    int slave = open(ptsname(port), O_RDWR | O_NOCTTY);
    struct termios t;
    tcgetattr(slave, &t);
    cfmakeraw(&t);
    tcsetattr(slave, TCSANOW, &t);
    fcntl(port, F_SETFL, O_NONBLOCK);
    printf("%s\n", ptsname(port));
    fflush(stdout);
    for (;;) {
        struct pollfd fds[2] = {{port, POLLIN, 0}, {0, POLLIN, 0}};
        poll(fds, 2, 5);
        if (fds[1].revents) return 0; /* stdin closed: the test is over */
        uint32_t now = millis();
        if (fds[0].revents & POLLIN) {
            uint8_t buf[64];
            ssize_t got = read(port, buf, sizeof buf);
            for (ssize_t i = 0; i < got; i++) receive(buf[i], now);
        }
        if (rx_overflowed) { rx_overflowed = 0; if (state != AWAITING_HELLO) fault(3, 0, now); }
        if (state != AWAITING_HELLO && now - last_rx >= 1000) { stop_motors(); state = AWAITING_HELLO; }
        if (state == RUNNING && now - last_command >= 300) {
            uint32_t since = now - last_command;
            stop_motors();
            state = DEADMAN_STOPPED;
            fault(1, since > 0xFFFF ? 0xFFFF : (uint16_t)since, now);
        }
        report_changes(now);
        if (state == AWAITING_HELLO) continue;
        if ((int32_t)(now - next_imu) >= 0) {
            uint8_t p[10];
            put32(p, now); put16(p + 4, (uint16_t)(int16_t)-1234); put16(p + 6, 100); put16(p + 8, 0);
            send(0x82, p, 10);
            next_imu += IMU_PERIOD;
        }
        if ((int32_t)(now - next_sonar) >= 0) {
            uint8_t p[6];
            put32(p, now); put16(p + 4, 456);
            send(0x83, p, 6);
            next_sonar += SONAR_PERIOD;
        }
        if ((int32_t)(now - next_beat) >= 0) heartbeat(now);
    }
}
