/* A blocking TWI (I2C) master whose every wait is bounded, so a dead or stuck bus costs about a
 * millisecond per transaction and never wedges the main loop (nor trips the watchdog). */
#include <util/twi.h>

#include "board.h"
#include "drivers.h"

#define TWI_SPIN 2000 /* ~1 ms at 16 MHz */

void twi_init(void)
{
    TWSR = 0; /* prescaler 1 */
    TWBR = (uint8_t)((F_CPU / TWI_HZ - 16) / 2);
    TWCR = _BV(TWEN);
}

static uint8_t wait(void)
{
    for (uint16_t i = 0; i < TWI_SPIN; i++)
        if (TWCR & _BV(TWINT))
            return TW_STATUS;
    /* Timed out: disable and re-enable the unit to let go of the bus. */
    TWCR = 0;
    TWCR = _BV(TWEN);
    return 0xFF;
}

static uint8_t start(uint8_t sla)
{
    TWCR = _BV(TWINT) | _BV(TWSTA) | _BV(TWEN);
    uint8_t s = wait();
    if (s != TW_START && s != TW_REP_START)
        return 0;
    TWDR = sla;
    TWCR = _BV(TWINT) | _BV(TWEN);
    s = wait();
    return s == TW_MT_SLA_ACK || s == TW_MR_SLA_ACK;
}

static void stop(void)
{
    TWCR = _BV(TWINT) | _BV(TWSTO) | _BV(TWEN);
    for (uint16_t i = 0; i < TWI_SPIN && (TWCR & _BV(TWSTO)); i++)
        ;
}

static uint8_t put(uint8_t byte)
{
    TWDR = byte;
    TWCR = _BV(TWINT) | _BV(TWEN);
    return wait() == TW_MT_DATA_ACK;
}

uint8_t twi_write(uint8_t addr, uint8_t reg, const uint8_t *data, uint8_t n)
{
    uint8_t ok = start((uint8_t)(addr << 1) | TW_WRITE) && put(reg);
    for (uint8_t i = 0; ok && i < n; i++)
        ok = put(data[i]);
    stop();
    return ok;
}

uint8_t twi_read(uint8_t addr, uint8_t reg, uint8_t *data, uint8_t n)
{
    uint8_t ok = start((uint8_t)(addr << 1) | TW_WRITE) && put(reg) && start((uint8_t)(addr << 1) | TW_READ);
    for (uint8_t i = 0; ok && i < n; i++) {
        uint8_t last = i + 1 == n;
        TWCR = _BV(TWINT) | _BV(TWEN) | (last ? 0 : _BV(TWEA));
        uint8_t s = wait();
        ok = s == (last ? TW_MR_DATA_NACK : TW_MR_DATA_ACK);
        if (ok)
            data[i] = TWDR;
    }
    stop();
    return ok;
}
