/*
 * PCA9685 at 50 Hz (PRE_SCALE 121 with its 25 MHz oscillator), channels 0..5 = joints 0..5, each
 * written as LEDn_ON = 0, LEDn_OFF = fw_servo_counts(angle) (units.h) at 0x06 + 4n.
 */
#include <util/delay.h>

#include "../src/hal.h"
#include "../src/units.h"
#include "board.h"
#include "drivers.h"

#define REG_MODE1 0x00
#define REG_LED0 0x06
#define REG_PRE_SCALE 0xFE
#define MODE1_SLEEP 0x10
#define MODE1_AI 0x20
#define PRESCALE_50HZ 121

static uint8_t ready;

static uint8_t try_init(void)
{
    uint8_t sleep = MODE1_SLEEP, prescale = PRESCALE_50HZ, wake = MODE1_AI;
    /* PRE_SCALE can only be written while the oscillator sleeps. */
    if (!twi_write(PCA9685_ADDR, REG_MODE1, &sleep, 1) || !twi_write(PCA9685_ADDR, REG_PRE_SCALE, &prescale, 1) ||
        !twi_write(PCA9685_ADDR, REG_MODE1, &wake, 1))
        return 0;
    _delay_us(500); /* the oscillator's start-up time */
    return 1;
}

void servo_init(void) { ready = try_init(); }

uint8_t hal_servo(uint8_t joint, uint16_t tenths)
{
    if (!ready && !(ready = try_init()))
        return 0;
    uint16_t off = fw_servo_counts(tenths);
    uint8_t regs[4] = {0, 0, (uint8_t)off, (uint8_t)(off >> 8)};
    if (!twi_write(PCA9685_ADDR, (uint8_t)(REG_LED0 + 4 * joint), regs, sizeof regs)) {
        ready = 0;
        return 0;
    }
    return 1;
}
