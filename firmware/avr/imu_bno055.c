/* BNO055 in NDOF fusion mode; the Euler registers' conversion is fw_euler_to_protocol (units.h). */
#include "../src/hal.h"
#include "board.h"
#include "../src/units.h"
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

void imu_poll(uint32_t now) { (void)now; /* the BNO055 fuses on its own; read once per IMU period */ }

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
    fw_euler_to_protocol(e, yaw, pitch, roll);
    return 1;
}
