/*
 * The host build's board: hal.h implemented by recorders and settable sensors, plus the entry
 * points tests/firmware/ drives through ctypes (virtual time in ms is always an argument).
 */
#include <stdint.h>
#include <string.h>

#include "../src/arm.h"
#include "../src/codec.h"
#include "../src/fusion.h"
#include "../src/hal.h"
#include "../src/proto.h"
#include "../src/stats.h"
#include "../src/units.h"

#define TX_CAP 65536

static uint8_t tx[TX_CAP];
static uint32_t tx_len, tx_overflow;
static int16_t motors[2];
static uint32_t motor_calls;
static uint8_t servo_ack = 1;
static uint16_t servo_pose[ARM_JOINTS];
static uint32_t servo_writes;
static uint8_t imu_ok = 1;
static int16_t imu[3];
static uint8_t sonar_outcome = HAL_SONAR_ANSWER, sonar_fired;
static uint16_t sonar_mm = 1000;
static uint32_t sonar_fired_at;

void hal_tx(const uint8_t *frame, uint8_t n)
{
    if (tx_len + n > TX_CAP) {
        tx_overflow++;
        return;
    }
    memcpy(tx + tx_len, frame, n);
    tx_len += n;
}

void hal_motors(int16_t left, int16_t right)
{
    motors[0] = left;
    motors[1] = right;
    motor_calls++;
}

uint8_t hal_servo(uint8_t joint, uint16_t tenths)
{
    if (!servo_ack)
        return 0;
    servo_pose[joint] = tenths;
    servo_writes++;
    return 1;
}

uint8_t hal_imu_read(int16_t *yaw, int16_t *pitch, int16_t *roll)
{
    if (!imu_ok)
        return 0;
    *yaw = imu[0];
    *pitch = imu[1];
    *roll = imu[2];
    return 1;
}

uint8_t hal_sonar_cycle(uint32_t now, uint16_t *mm, uint32_t *t_ping)
{
    uint8_t outcome = sonar_fired ? sonar_outcome : HAL_SONAR_NONE;
    *mm = sonar_mm;
    *t_ping = sonar_fired_at;
    sonar_fired = 1;
    sonar_fired_at = now;
    return outcome;
}

/* -- entry points for the tests -------------------------------------------------------------- */

void host_reset(uint32_t now)
{
    tx_len = tx_overflow = motor_calls = servo_writes = 0;
    servo_ack = imu_ok = 1;
    memset(imu, 0, sizeof imu);
    memset(servo_pose, 0, sizeof servo_pose);
    sonar_outcome = HAL_SONAR_ANSWER;
    sonar_mm = 1000;
    sonar_fired = 0;
    fw_stats.wdt_resets = 0;
    fw_init(now);
}

void host_feed(const uint8_t *data, uint32_t n, uint32_t now)
{
    for (uint32_t i = 0; i < n; i++)
        fw_rx(data[i], now);
}

uint32_t host_tx_take(uint8_t *out, uint32_t cap)
{
    uint32_t n = tx_len < cap ? tx_len : cap;
    memcpy(out, tx, n);
    memmove(tx, tx + n, tx_len - n);
    tx_len -= n;
    return n;
}

uint32_t host_tx_overflow(void) { return tx_overflow; }
int16_t host_motor(uint8_t right) { return motors[right ? 1 : 0]; }
uint32_t host_motor_calls(void) { return motor_calls; }
uint16_t host_servo(uint8_t joint) { return joint < ARM_JOINTS ? servo_pose[joint] : 0; }
uint32_t host_servo_writes(void) { return servo_writes; }
void host_set_servo_ack(uint8_t ack) { servo_ack = ack; }
void host_set_imu(uint8_t ok, int16_t yaw, int16_t pitch, int16_t roll)
{
    imu_ok = ok;
    imu[0] = yaw;
    imu[1] = pitch;
    imu[2] = roll;
}
void host_set_sonar(uint8_t outcome, uint16_t mm)
{
    sonar_outcome = outcome;
    sonar_mm = mm;
}
volatile struct fw_stats *host_stats(void) { return &fw_stats; }
uint32_t host_stats_size(void) { return sizeof fw_stats; }
uint8_t host_pwm_duty(int16_t v) { return fw_pwm_duty(v); }
uint8_t host_primitive(uint8_t index, uint16_t *joints)
{
    if (index >= ARM_PRIMITIVES)
        return 0;
    for (uint8_t j = 0; j < ARM_JOINTS; j++)
        joints[j] = arm_primitives[index].joints[j];
    joints[ARM_JOINTS] = arm_primitives[index].moving_ms;
    return 1;
}

/* The drivers' unit conversions (units.h), for the tests. */
void host_euler(const uint8_t *e, int16_t *out)
{
    fw_euler_to_protocol(e, &out[0], &out[1], &out[2]);
}
uint16_t host_echo_mm(uint16_t counts) { return fw_echo_mm(counts); }
uint16_t host_servo_counts(uint16_t tenths) { return fw_servo_counts(tenths); }

/* A watchdog reset, as main.c sees one: the state machine starts over, the count goes on. */
void host_watchdog_reset(uint32_t now)
{
    tx_len = 0;
    fw_stats.wdt_resets++;
    fw_init(now);
    fw_watchdog_reset_seen();
}

/* The MPU-6050 build's complementary filter (src/fusion.c), fed by the tests. */
static struct fw_fusion fusion;
void host_fusion_reset(void) { fw_fusion_init(&fusion); }
void host_fusion_update(const int16_t *acc, const int16_t *gyro, uint16_t dt_ms) { fw_fusion_update(&fusion, acc, gyro, dt_ms); }
uint8_t host_fusion_calibrated(void) { return fw_fusion_calibrated(&fusion); }
void host_fusion_angles(int16_t *out) { fw_fusion_angles(&fusion, out, out + 1, out + 2); }
