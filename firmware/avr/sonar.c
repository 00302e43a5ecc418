/*
 * HC-SR04: a 10 us pulse on TRIG fires a ping; ECHO stays high for the sound's round trip.
 * Timer1 runs free at 16 MHz / 64 (4 us a count) and captures both edges on ICP1 (D8).
 * Distance: mm = echo_us * 0.1715 (343 m/s, there and back), so a rig emulating the sensor holds
 * ECHO high for distance_mm / 0.1715 us. Beyond 4000 mm, or an echo still high at the next
 * period, is "no echo" (0xFFFF); an echo line that never rose is a sensor that did not answer.
 */
#include <avr/interrupt.h>
#include <util/atomic.h>
#include <util/delay.h>

#include "../src/hal.h"
#include "../src/units.h"
#include "board.h"
#include "drivers.h"

#define PHASE_RISE 0
#define PHASE_FALL 1
#define PHASE_DONE 2

static volatile uint16_t rise, fall;
static volatile uint8_t phase;
static uint8_t fired;
static uint32_t fired_at;

void sonar_init(void)
{
    PORTB &= (uint8_t)~_BV(SONAR_TRIG);
    DDRB |= _BV(SONAR_TRIG);
    DDRB &= (uint8_t)~_BV(SONAR_ECHO);
    TCCR1A = 0;
    TCCR1B = _BV(ICNC1) | _BV(ICES1) | _BV(CS11) | _BV(CS10);
    TIMSK1 = _BV(ICIE1);
}

ISR(TIMER1_CAPT_vect)
{
    uint16_t t = ICR1;
    if (phase == PHASE_RISE) {
        rise = t;
        phase = PHASE_FALL;
        TCCR1B &= (uint8_t)~_BV(ICES1);
        TIFR1 = _BV(ICF1);
    } else if (phase == PHASE_FALL) {
        fall = t;
        phase = PHASE_DONE;
    }
}

uint8_t hal_sonar_cycle(uint32_t now, uint16_t *mm, uint32_t *t_ping)
{
    uint8_t outcome = HAL_SONAR_NONE;
    if (fired) {
        uint8_t p;
        uint16_t width;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
            p = phase;
            width = (uint16_t)(fall - rise);
        }
        *t_ping = fired_at;
        if (p == PHASE_RISE) {
            outcome = HAL_SONAR_SILENT;
        } else {
            *mm = p == PHASE_DONE ? fw_echo_mm(width) : SONAR_NO_ECHO;
            outcome = HAL_SONAR_ANSWER;
        }
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        phase = PHASE_RISE;
        TCCR1B |= _BV(ICES1);
        TIFR1 = _BV(ICF1);
    }
    PORTB |= _BV(SONAR_TRIG);
    _delay_us(10);
    PORTB &= (uint8_t)~_BV(SONAR_TRIG);
    fired = 1;
    fired_at = now;
    return outcome;
}
