/*
 * MPU-6050 (address 0x68, AD0 low) read at 100 Hz from the main loop (imu_poll) and fused on the
 * chip by a complementary filter (../src/fusion.c). The ImuReport takes the latest attitude.
 * Registers: the MPU-6000/6050 Register Map, revision 4.2.
 */
#include "board.h" /* first: its sign overrides come before fusion.h's defaults */
#include "../src/fusion.h"
#include "../src/hal.h"
#include "../src/proto.h"
#include "drivers.h"

#define REG_SMPLRT_DIV 0x19
#define REG_ACCEL_XOUT_H 0x3B /* 14 bytes, big-endian: accel x y z, temperature, gyro x y z */
#define REG_PWR_MGMT_1 0x6B
#define REG_WHO_AM_I 0x75
#define WHO_AM_I 0x68
#define READ_MS 10       /* 100 Hz, the rate the chip samples at with SMPLRT_DIV 9 and its DLPF on */
#define START_UP_MS 50   /* the gyro's start-up time after waking is 30 ms */

static struct fw_fusion fusion;
static uint8_t ready, have_sample;
static uint32_t next_read, last_sample;

void imu_init(void)
{
    ready = have_sample = 0;
    next_read = 0;
    fw_fusion_init(&fusion);
}

static uint8_t try_init(uint32_t now)
{
    /* Wake on the x gyro's PLL; 1 kHz / (1 + 9) = 100 Hz with the DLPF at 44 Hz; +-2000 deg/s;
     * +-2 g. A chip that reset (brown-out, a glitch) comes back asleep: set it up again. */
    static const uint8_t setup[5][2] = {
        {REG_PWR_MGMT_1, 0x01}, {REG_SMPLRT_DIV, 9}, {0x1A, 0x03}, {0x1B, 0x18}, {0x1C, 0x00},
    };
    uint8_t id = 0, power = 0;
    if (!twi_read(MPU6050_ADDR, REG_WHO_AM_I, &id, 1) || id != WHO_AM_I ||
        !twi_read(MPU6050_ADDR, REG_PWR_MGMT_1, &power, 1))
        return 0;
    if (power == setup[0][1]) {
        next_read = now; /* still awake as set up: a read failed on the bus, the chip is fine */
        return 1;
    }
    for (uint8_t i = 0; i < 5; i++)
        if (!twi_write(MPU6050_ADDR, setup[i][0], &setup[i][1], 1))
            return 0;
    next_read = now + START_UP_MS;
    return 1;
}

static int16_t be16(const uint8_t *p) { return (int16_t)((uint16_t)p[0] << 8 | p[1]); }

void imu_poll(uint32_t now)
{
    if ((int32_t)(now - next_read) < 0)
        return;
    next_read = now + READ_MS;
    if (!ready) {
        ready = try_init(now);
        return;
    }
    uint8_t b[14];
    if (!twi_read(MPU6050_ADDR, REG_ACCEL_XOUT_H, b, sizeof b)) {
        ready = 0; /* it may have reset: check its id and set it up again */
        return;
    }
    int16_t acc[3] = {be16(b), be16(b + 2), be16(b + 4)};
    int16_t gyro[3] = {be16(b + 8), be16(b + 10), be16(b + 12)};
    /* A missed read is bridged: the next sample integrates the whole gap (up to 100 ms). */
    uint32_t dt = have_sample ? now - last_sample : 0;
    fw_fusion_update(&fusion, acc, gyro, dt > 0xFFFF ? 0xFFFF : (uint16_t)dt);
    have_sample = 1;
    last_sample = now;
}

uint8_t hal_imu_read(int16_t *yaw, int16_t *pitch, int16_t *roll)
{
    /* A reading is the filter's state fed within the last IMU period; otherwise the chip is not
     * answering and the period sends nothing. */
    if (!have_sample || (int32_t)(millis() - last_sample) > FW_IMU_PERIOD_MS)
        return 0;
    fw_fusion_angles(&fusion, yaw, pitch, roll);
    /* -18000 flipped is 18000, outside the range: it is the same angle. */
    if (MPU_YAW_SIGN < 0 && *yaw != -18000)
        *yaw = (int16_t)-*yaw;
    if (MPU_PITCH_SIGN < 0)
        *pitch = (int16_t)-*pitch;
    if (MPU_ROLL_SIGN < 0 && *roll != -18000)
        *roll = (int16_t)-*roll;
    return 1;
}
