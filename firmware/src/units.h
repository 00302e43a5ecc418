/*
 * The drivers' unit conversions, kept apart from the registers so that the host build (and its
 * tests) check the same arithmetic the chip runs. docs/firmware.md states each of them.
 */
#ifndef TRACKD_FW_UNITS_H
#define TRACKD_FW_UNITS_H

#include <stdint.h>

/* Flip a sign (in firmware/avr/board.h, before this header) when the BNO055 is mounted another
 * way round; docs/firmware.md says how to check them. */
#ifndef IMU_YAW_SIGN
#define IMU_YAW_SIGN (-1) /* the chip's heading grows clockwise, the protocol's yaw counter-clockwise */
#endif
#ifndef IMU_PITCH_SIGN
#define IMU_PITCH_SIGN 1
#endif
#ifndef IMU_ROLL_SIGN
#define IMU_ROLL_SIGN 1
#endif

#define SONAR_MAX_MM 4000
#define SONAR_NO_ECHO 0xFFFF

/* Hundredths of a degree wrapped into -18000..17999. */
static inline int16_t fw_wrap_cdeg(int32_t cdeg)
{
    cdeg %= 36000;
    if (cdeg >= 18000)
        cdeg -= 36000;
    else if (cdeg < -18000)
        cdeg += 36000;
    return (int16_t)cdeg;
}

/* One BNO055 Euler register (int16 LE, 1/16 degree) in hundredths of a degree. */
static inline int32_t fw_q16_cdeg(const uint8_t *p) { return (int32_t)(int16_t)(p[0] | (p[1] << 8)) * 25 / 4; }

/*
 * The six bytes at 0x1A..0x1F (heading, roll, pitch in the chip's names) as the protocol's angles.
 * With the chip's default axes and Windows orientation, its "roll" (0x1C) is the +-90 degree angle
 * and its "pitch" (0x1E) the +-180 degree one: they are the protocol's pitch and roll.
 */
static inline void fw_euler_to_protocol(const uint8_t e[6], int16_t *yaw, int16_t *pitch, int16_t *roll)
{
    int32_t p = IMU_PITCH_SIGN * fw_q16_cdeg(e + 2);
    *yaw = fw_wrap_cdeg(IMU_YAW_SIGN * fw_q16_cdeg(e));
    *pitch = (int16_t)(p > 9000 ? 9000 : p < -9000 ? -9000 : p);
    *roll = fw_wrap_cdeg(IMU_ROLL_SIGN * fw_q16_cdeg(e + 4));
}

/* HC-SR04 echo width in Timer1 counts of 4 us as mm (0.1715 mm/us: 343 m/s there and back);
 * beyond SONAR_MAX_MM is no echo. */
static inline uint16_t fw_echo_mm(uint16_t counts)
{
    uint32_t mm = (uint32_t)counts * 686 / 1000;
    return mm <= SONAR_MAX_MM ? (uint16_t)mm : SONAR_NO_ECHO;
}

/* A joint angle in tenths of a degree (0..1800) as PCA9685 counts at 50 Hz: 500..2500 us of the
 * 20000 us period in 4096 steps. */
static inline uint16_t fw_servo_counts(uint16_t tenths)
{
    uint32_t us = 500 + (uint32_t)tenths * 2000 / 1800;
    return (uint16_t)(us * 4096 / 20000);
}

#endif
