/* TB6612FNG: Timer0 fast PWM (16 MHz / 8 / 256 = 7.8 kHz) on OC0A (left) and OC0B (right). */
#include <avr/io.h>

#include "../src/hal.h"
#include "../src/proto.h"
#include "board.h"
#include "drivers.h"

void motors_init(void)
{
    PORTD &= (uint8_t)~(_BV(MOTOR_PWMA) | _BV(MOTOR_AIN1) | _BV(MOTOR_AIN2) | _BV(MOTOR_PWMB) | _BV(MOTOR_BIN1) | _BV(MOTOR_BIN2));
    DDRD |= _BV(MOTOR_PWMA) | _BV(MOTOR_AIN1) | _BV(MOTOR_AIN2) | _BV(MOTOR_PWMB) | _BV(MOTOR_BIN1) | _BV(MOTOR_BIN2);
    OCR0A = OCR0B = 0;
    TCCR0A = _BV(WGM01) | _BV(WGM00);
    TCCR0B = _BV(CS01);
    PORTB |= _BV(MOTOR_STBY);
    DDRB |= _BV(MOTOR_STBY);
}

void hal_motors(int16_t left, int16_t right)
{
    uint8_t a = fw_pwm_duty(left), b = fw_pwm_duty(right);
    uint8_t d = PORTD & (uint8_t)~(_BV(MOTOR_AIN1) | _BV(MOTOR_AIN2) | _BV(MOTOR_BIN1) | _BV(MOTOR_BIN2));
    if (left > 0)
        d |= _BV(MOTOR_AIN1);
    else if (left < 0)
        d |= _BV(MOTOR_AIN2);
    if (right > 0)
        d |= _BV(MOTOR_BIN1);
    else if (right < 0)
        d |= _BV(MOTOR_BIN2);
    /* Fast PWM at OCR = 0 still pulses one count in 256: a zero duty disconnects the pin (low). */
    uint8_t tccr = TCCR0A & (uint8_t)~(_BV(COM0A1) | _BV(COM0B1));
    if (a)
        tccr |= _BV(COM0A1);
    if (b)
        tccr |= _BV(COM0B1);
    OCR0A = a;
    OCR0B = b;
    TCCR0A = tccr;
    PORTD = d;
}
