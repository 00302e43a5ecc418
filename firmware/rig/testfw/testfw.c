/* The rig's own test program: echoes the UART, sets OCR0A from 'P' <duty>, on 'S' triggers the
 * sonar once and answers 'E' <echo width in us, uint16 LE> (0xFFFF: no echo in 30 ms), and on 'W'
 * hangs with the watchdog on (so the rig's reset counters can be checked). It starts with 'R' and
 * MCUSR. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>
#include <util/delay.h>

static volatile uint8_t rx[64];
static volatile uint8_t rx_head, rx_tail;

ISR(USART_RX_vect)
{
	uint8_t b = UDR0;
	uint8_t next = (rx_head + 1) & 63;
	if (next != rx_tail) {
		rx[rx_head] = b;
		rx_head = next;
	}
}

static int getb(void)
{
	if (rx_tail == rx_head)
		return -1;
	uint8_t b = rx[rx_tail];
	rx_tail = (rx_tail + 1) & 63;
	return b;
}

static void putb(uint8_t b)
{
	while (!(UCSR0A & _BV(UDRE0)))
		;
	UDR0 = b;
}

static uint16_t sonar(void)
{
	PORTB |= _BV(PB1);
	_delay_us(12);
	PORTB &= ~_BV(PB1);
	TCCR1B = _BV(CS11); /* 2 MHz: 0.5 us a count */
	TCNT1 = 0;
	while (!(PINB & _BV(PB0)))
		if (TCNT1 > 60000)
			return 0xFFFF;
	TCNT1 = 0;
	while (PINB & _BV(PB0))
		if (TCNT1 > 60000)
			return 0xFFFF;
	return TCNT1 / 2;
}

int main(void)
{
	uint8_t cause = MCUSR;
	MCUSR = 0;
	wdt_disable();
	UCSR0A = _BV(U2X0);
	UBRR0 = 16;
	UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
	UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
	DDRD = _BV(PD6) | _BV(PD7);
	DDRB = _BV(PB1);
	TCCR0A = _BV(COM0A1) | _BV(WGM01) | _BV(WGM00);
	TCCR0B = _BV(CS01) | _BV(CS00);
	sei();
	putb('R');
	putb(cause);
	for (;;) {
		int b = getb();
		if (b < 0)
			continue;
		if (b == 'P') {
			while ((b = getb()) < 0)
				;
			OCR0A = (uint8_t)b;
			PORTD |= _BV(PD7);
		} else if (b == 'S') {
			uint16_t us = sonar();
			putb('E');
			putb(us & 0xFF);
			putb(us >> 8);
		} else if (b == 'W') {
			wdt_enable(WDTO_15MS);
			for (;;)
				;
		} else {
			putb((uint8_t)b);
		}
	}
}
