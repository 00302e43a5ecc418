#include <avr/interrupt.h>
#include <util/atomic.h>

#include "drivers.h"

static volatile uint32_t ms;

void clock_init(void)
{
    /* Timer2, CTC, 16 MHz / 128 / 125 = 1 kHz */
    TCCR2A = _BV(WGM21);
    TCCR2B = _BV(CS22) | _BV(CS20);
    OCR2A = 124;
    TIMSK2 = _BV(OCIE2A);
}

ISR(TIMER2_COMPA_vect) { ms++; }

uint32_t millis(void)
{
    uint32_t now;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { now = ms; }
    return now;
}
