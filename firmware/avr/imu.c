/*
 * BNO055 in NDOF fusion mode. Euler angles at 0x1A..0x1F, int16 little-endian, 1/16 degree, in
 * the chip's order heading, roll, pitch. With the chip's default axes and Windows orientation
 * its "roll" is the +-90 degree angle and its "pitch" the +-180 degree one, so (docs/firmware.md):
 *   protocol yaw   = IMU_YAW_SIGN   * heading (wrapped into -180..180)
 *   protocol pitch = IMU_PITCH_SIGN * register 0x1C (clamped to +-90)
 *   protocol roll  = IMU_ROLL_SIGN  * register 0x1E (wrapped into -180..180)
 * each * 100 / 16 for hundredths of a degree.
 */
#include "../src/hal.h"
#include "board.h"
#include "drivers.h"

#define REG_CHIP_ID 0x00
#define REG_EULER 0x1A
#define REG_OPR_MODE 0x3D
#define CHIP_ID 0xA0
#define MODE_NDOF 0x0C
#define MODE_SWITCH_MS 20 /* config -> fusion mode takes 7 ms; the first output a little more */

static uint8_t ready;
static uint32_t ready_at;

void imu_init(void) { ready = 0; }

static uint8_t try_init(void)
{
    uint8_t id = 0, mode = MODE_NDOF;
    /* The BNO055 answers some 650 ms after power-up; until it does every period retries. */
    if (!twi_read(BNO055_ADDR, REG_CHIP_ID, &id, 1) || id != CHIP_ID)
        return 0;
    if (!twi_write(BNO055_ADDR, REG_OPR_MODE, &mode, 1))
        return 0;
    ready_at = millis() + MODE_SWITCH_MS;
    return 1;
}

static int16_t wrap_cdeg(int32_t cdeg)
{
    cdeg %= 36000;
    if (cdeg >= 18000)
        cdeg -= 36000;
    else if (cdeg < -18000)
        cdeg += 36000;
    return (int16_t)(cdeg == 18000 ? -18000 : cdeg);
}

static int32_t cdeg(const uint8_t *p) { return (int32_t)(int16_t)(p[0] | (p[1] << 8)) * 25 / 4; }

uint8_t hal_imu_read(int16_t *yaw, int16_t *pitch, int16_t *roll)
{
    if (!ready) {
        ready = try_init();
        return 0;
    }
    if ((int32_t)(millis() - ready_at) < 0)
        return 0;
    uint8_t e[6];
    if (!twi_read(BNO055_ADDR, REG_EULER, e, sizeof e)) {
        ready = 0; /* it may have reset: check its id and set the mode again */
        return 0;
    }
    int32_t p = IMU_PITCH_SIGN * cdeg(e + 2);
    *yaw = wrap_cdeg(IMU_YAW_SIGN * cdeg(e));
    *pitch = (int16_t)(p > 9000 ? 9000 : p < -9000 ? -9000 : p);
    *roll = wrap_cdeg(IMU_ROLL_SIGN * cdeg(e + 4));
    return 1;
}
