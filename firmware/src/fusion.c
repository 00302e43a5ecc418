#include "fusion.h"

#include <math.h>

#define DEG_PER_RAD 57.29578f

static float wrap180(float deg)
{
    while (deg >= 180.0f)
        deg -= 360.0f;
    while (deg < -180.0f)
        deg += 360.0f;
    return deg;
}

void fw_fusion_init(struct fw_fusion *f)
{
    f->yaw = f->pitch = f->roll = 0.0f;
    for (uint8_t i = 0; i < 3; i++) {
        f->bias[i] = 0.0f;
        f->sum[i] = 0;
    }
    f->samples = 0;
    f->started = 0;
}

uint8_t fw_fusion_calibrated(const struct fw_fusion *f) { return f->samples >= FUSION_CALIB_SAMPLES; }

void fw_fusion_update(struct fw_fusion *f, const int16_t acc[3], const int16_t gyro[3], uint16_t dt_ms)
{
    float ax = acc[0], ay = acc[1], az = acc[2];
    /* Gravity seen in the chip's axes: nose up tilts +x upward, right side down tilts +y (left)
     * upward, so the specific force (up) gains +x and +y components. */
    float acc_pitch = atan2f(ax, sqrtf(ay * ay + az * az)) * DEG_PER_RAD;
    float acc_roll = atan2f(ay, az) * DEG_PER_RAD;
    if (!f->started) {
        f->pitch = acc_pitch;
        f->roll = acc_roll;
        f->started = 1;
    }
    if (f->samples < FUSION_CALIB_SAMPLES) {
        /* Still calibrating: the robot is assumed still, so yaw stays 0 and the accelerometer
         * alone gives pitch and roll. */
        for (uint8_t i = 0; i < 3; i++)
            f->sum[i] += gyro[i];
        if (++f->samples == FUSION_CALIB_SAMPLES)
            for (uint8_t i = 0; i < 3; i++)
                f->bias[i] = (float)f->sum[i] / FUSION_CALIB_SAMPLES;
        f->pitch = acc_pitch;
        f->roll = acc_roll;
        return;
    }
    float dt = dt_ms <= FUSION_MAX_DT_MS ? dt_ms / 1000.0f : 0.0f;
    float gx = (gyro[0] - f->bias[0]) / FUSION_GYRO_LSB_PER_DPS;
    float gy = (gyro[1] - f->bias[1]) / FUSION_GYRO_LSB_PER_DPS;
    float gz = (gyro[2] - f->bias[2]) / FUSION_GYRO_LSB_PER_DPS;
    /* Body rates to angle rates, for the rotation yaw about z, then -pitch about y, then roll
     * about x (the chip's x forward, y left, z up: +z turns the nose left, +y lowers the nose,
     * +x lowers the right side). Level, they are the rates themselves; tilted, part of a turn
     * shows on y, and leaving that out would leak pitch into yaw. */
    float sr = sinf(f->roll / DEG_PER_RAD), cr = cosf(f->roll / DEG_PER_RAD);
    float cp = cosf(f->pitch / DEG_PER_RAD), sp = sinf(f->pitch / DEG_PER_RAD);
    if (cp < 0.01f)
        cp = 0.01f; /* pointing straight up or down, yaw and roll are one angle */
    float yaw_rate = (gy * sr + gz * cr) / cp;
    float pitch_rate = -(gy * cr - gz * sr);
    float roll_rate = gx - yaw_rate * sp;
    float k = dt / (FUSION_TAU_S + dt); /* the accelerometer's share of this step */
    f->yaw = wrap180(f->yaw + yaw_rate * dt);
    float pitch = f->pitch + pitch_rate * dt;
    f->pitch = pitch + k * (acc_pitch - pitch);
    float roll = wrap180(f->roll + roll_rate * dt);
    f->roll = wrap180(roll + k * wrap180(acc_roll - roll));
    for (uint8_t i = 0; i < 3; i++) {
        if (gyro[i] >= FUSION_GYRO_SATURATED || gyro[i] <= -FUSION_GYRO_SATURATED) {
            /* A tumble or a knock faster than the gyro's range: integrating what it clipped
             * would leave pitch and roll off for seconds (the filter's time constant), so
             * gravity gives them now. Yaw keeps what was integrated: nothing better exists. */
            f->pitch = acc_pitch;
            f->roll = acc_roll;
            break;
        }
    }
}

static int16_t cdeg(float deg, int16_t lo, int16_t hi)
{
    float c = deg * 100.0f;
    int32_t v = (int32_t)(c < 0 ? c - 0.5f : c + 0.5f);
    return (int16_t)(v < lo ? lo : v > hi ? hi : v);
}

void fw_fusion_angles(const struct fw_fusion *f, int16_t *yaw, int16_t *pitch, int16_t *roll)
{
    /* wrap180 keeps yaw and roll in -180..180; 180.00 itself rounds to 18000, wrap it too. */
    int16_t y = cdeg(f->yaw, -18000, 18000);
    int16_t r = cdeg(f->roll, -18000, 18000);
    *yaw = y == 18000 ? -18000 : y;
    *roll = r == 18000 ? -18000 : r;
    *pitch = cdeg(f->pitch, -9000, 9000);
}
