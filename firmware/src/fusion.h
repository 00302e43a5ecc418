/*
 * The MPU-6050's attitude, fused on the chip: a complementary filter. The gyro's rates are
 * integrated (yaw, pitch, roll), and pitch and roll are pulled toward the accelerometer's view of
 * gravity with a time constant of FUSION_TAU_S, which cancels the gyro's drift on those two axes.
 * Yaw has no such reference (the MPU-6050 has no magnetometer): it is the integrated rate, zero at
 * power-up, and its drift is what the bias calibration leaves (docs/firmware.md gives the figure).
 *
 * Axes: the breakout flat, component side up, its x arrow pointing forward (y to the left, z up).
 * Hardware-independent so that the host tests run the same arithmetic the chip does.
 */
#ifndef TRACKD_FW_FUSION_H
#define TRACKD_FW_FUSION_H

#include <stdint.h>

/* Gyro samples averaged at power-up for its zero-rate bias (1 s at 100 Hz): keep the robot still. */
#define FUSION_CALIB_SAMPLES 100
/* The complementary filter's time constant: the accelerometer's pull on pitch and roll. */
#define FUSION_TAU_S 0.5f
/* The gyro's scale at FS_SEL = 3 (+-2000 deg/s): 16.4 LSB per deg/s. The widest range, so that
 * a tumble off a ledge stays within it; the calibration averages below one LSB. */
#define FUSION_GYRO_LSB_PER_DPS 16.4f
/* A gyro reading this far out is saturated (about 1950 deg/s): the turn it measured is lost,
 * so pitch and roll are taken from the accelerometer at once. */
#define FUSION_GYRO_SATURATED 32000
/* A gap between samples longer than this is not integrated (the rate before it is unknown). */
#define FUSION_MAX_DT_MS 100

/* Mounting: define one as -1 in firmware/avr/board.h for a breakout mounted another way; the
 * driver (firmware/avr/imu_mpu6050.c) applies them to fw_fusion_angles' output. */
#ifndef MPU_YAW_SIGN
#define MPU_YAW_SIGN 1
#endif
#ifndef MPU_PITCH_SIGN
#define MPU_PITCH_SIGN 1
#endif
#ifndef MPU_ROLL_SIGN
#define MPU_ROLL_SIGN 1
#endif

struct fw_fusion {
    float yaw, pitch, roll; /* degrees */
    float bias[3];          /* the gyro's zero-rate output, LSB */
    int32_t sum[3];         /* calibration sums */
    uint8_t samples;        /* calibration samples taken, up to FUSION_CALIB_SAMPLES */
    uint8_t started;        /* pitch and roll set from the first sample */
};

void fw_fusion_init(struct fw_fusion *f);
/* One sample: accel (any scale) and gyro (FUSION_GYRO_LSB_PER_DPS) x, y, z in the chip's axes,
 * dt_ms after the previous sample (0 for the first). */
void fw_fusion_update(struct fw_fusion *f, const int16_t acc[3], const int16_t gyro[3], uint16_t dt_ms);
/* 1 once calibrated (yaw integrates from then on); pitch and roll are valid from the first sample. */
uint8_t fw_fusion_calibrated(const struct fw_fusion *f);
/* The attitude in the protocol's units and signs (hundredths of a degree, yaw counter-clockwise,
 * pitch nose up, roll right side down). */
void fw_fusion_angles(const struct fw_fusion *f, int16_t *yaw, int16_t *pitch, int16_t *roll);

#endif
