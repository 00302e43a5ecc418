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
static uint8_t state = AWAITING_HELLO;
static uint16_t faults = 0, rx_errors = 0;
static int16_t motor_left = 0, motor_right = 0;
static uint32_t last_command = 0, last_rx = 0, next_imu = 0, next_sonar = 0, next_beat = 0;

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

static void stop_motors(void) { motor_left = motor_right = 0; }

static void heartbeat(uint32_t now) {
    uint8_t p[9];
    put32(p, now); p[4] = state; put16(p + 5, faults); put16(p + 7, rx_errors);
    send(0x84, p, 9);
    next_beat = now + 200;
}

static void fault(uint8_t code, uint16_t detail, uint32_t now) {
    uint8_t p[7];
    faults |= 1u << (code - 1);
    put32(p, now); p[4] = code; put16(p + 5, detail);
    send(0x85, p, 7);
    heartbeat(now);
}

static void command_accepted(uint32_t now) {
    last_command = now;
    faults &= ~((1u << 0) | (1u << 1));
    state = RUNNING;
}

static void handle(const uint8_t *raw, uint8_t n, uint32_t now) {
    uint8_t version = raw[0], id = raw[1], len = raw[3];
    const uint8_t *p = raw + 4;
    if (version != 1 && id != 0x01) return;
    last_rx = now;
    if (id == 0x01) {
        if (len != 5) { rx_errors++; return; }
        uint8_t ack[10 + 8];
        uint8_t result = p[0] != 1 ? 1 : get32(p + 1) != SCHEMA_HASH ? 2 : 0;
        stop_motors();
        state = AWAITING_HELLO;
        ack[0] = 1; put32(ack + 1, SCHEMA_HASH); ack[5] = result;
        put16(ack + 6, IMU_PERIOD); put16(ack + 8, SONAR_PERIOD);
        memcpy(ack + 10, "c-peer 1", 8);
        send(0x81, ack, 18);
        if (result == 0) {
            state = RUNNING; faults = 0; last_command = now;
            next_imu = now + IMU_PERIOD; next_sonar = now + SONAR_PERIOD; next_beat = now;
        }
        return;
    }
    if (state == AWAITING_HELLO) return;
    if (id == 0x02 && len == 4) {
        int16_t l = (int16_t)get16(p), r = (int16_t)get16(p + 2);
        if (l < -1000 || l > 1000 || r < -1000 || r > 1000) { fault(2, id, now); return; }
        motor_left = l; motor_right = r;
        command_accepted(now);
    } else if (id == 0x03 && len == 1) {
        if (p[0] > 4) { fault(2, id, now); return; }
        command_accepted(now);
    } else if (id == 0x05 && len == 1) {
        uint8_t ack[5];
        stop_motors();
        command_accepted(now);
        state = SAFE_STOPPED;
        ack[0] = p[0]; put32(ack + 1, now);
        send(0x86, ack, 5);
        heartbeat(now);
    } else if (id == 0x06 && len == 4) {
        /* keeps the session open only */
    } else if (id == 0x04 && len == 14) {
        command_accepted(now);
    } else {
        rx_errors++;
    }
    (void)n;
}

static void frame_end(uint32_t now) {
    uint8_t raw[MAX_ENCODED];
    uint8_t n = 0, i = 0;
    while (i < rx_len) {
        uint8_t code = rx[i];
        if (code == 0 || i + code > rx_len) { rx_errors++; return; }
        memcpy(raw + n, rx + i + 1, code - 1);
        n += code - 1;
        i += code;
        if (code != 0xFF && i < rx_len) raw[n++] = 0;
    }
    if (n < 6 || raw[3] != n - 6 || crc16_ibm3740(raw, n - 2) != get16(raw + n - 2)) { rx_errors++; return; }
    handle(raw, n, now);
}

static void receive(uint8_t byte, uint32_t now) {
    if (byte == 0) {
        if (!rx_skipping && rx_len) frame_end(now);
        rx_len = 0; rx_skipping = 0;
    } else if (!rx_skipping) {
        if (rx_len == MAX_ENCODED) { rx_skipping = 1; rx_errors++; rx_len = 0; }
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
        if (state != AWAITING_HELLO && now - last_rx >= 1000) { stop_motors(); state = AWAITING_HELLO; }
        if (state == RUNNING && now - last_command >= 300) {
            stop_motors();
            state = DEADMAN_STOPPED;
            fault(1, (uint16_t)(now - last_command), now);
        }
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
