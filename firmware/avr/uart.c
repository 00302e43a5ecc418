/* USART0 at 115200 baud (U2X0=1, UBRR0=16: 117647 baud, +2.1 %), interrupt-driven both ways. */
#include <avr/interrupt.h>
#include <util/atomic.h>

#include "../src/hal.h"
#include "../src/stats.h"
#include "drivers.h"

#define RX_SIZE 64 /* 5.5 ms of input at full rate; powers of two keep the index math cheap */
#define TX_SIZE 128

static volatile uint8_t rx_ring[RX_SIZE], tx_ring[TX_SIZE];
static volatile uint8_t rx_head, rx_tail, tx_head, tx_tail;

void uart_init(void)
{
    UBRR0 = 16;
    UCSR0A = _BV(U2X0);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
}

ISR(USART_RX_vect)
{
    uint8_t status = UCSR0A;
    uint8_t byte = UDR0;
    if (status & _BV(DOR0))
        fw_stats.uart_overruns++;
    uint8_t next = (uint8_t)((rx_head + 1) & (RX_SIZE - 1));
    if (next == rx_tail) {
        fw_stats.bytes_dropped++; /* a full ring drops the byte: the frame it was in fails its CRC */
        return;
    }
    rx_ring[rx_head] = byte;
    rx_head = next;
}

ISR(USART_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_ring[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1) & (TX_SIZE - 1));
}

uint8_t uart_getc(uint8_t *byte)
{
    if (rx_head == rx_tail)
        return 0;
    *byte = rx_ring[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1) & (RX_SIZE - 1));
    return 1;
}

uint8_t uart_pending(void) { return rx_head != rx_tail; }

uint32_t uart_lost(void)
{
    uint32_t n;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { n = fw_stats.bytes_dropped + fw_stats.uart_overruns; }
    return n;
}

static uint8_t tx_free(void) { return (uint8_t)((tx_tail - tx_head - 1) & (TX_SIZE - 1)); }

void hal_tx(const uint8_t *frame, uint8_t n)
{
    /* Never wait for room: a main loop blocked on output stops reading input, and the commands
     * it would then drop (a SafeStop among them) matter more than any report. Output beyond the
     * line's rate (a flood of requests that each get an answer) is dropped whole and counted;
     * a partial frame would only cost the host a CRC error. */
    if (tx_free() < n) {
        fw_stats.tx_dropped++;
        return;
    }
    for (uint8_t i = 0; i < n; i++) {
        tx_ring[tx_head] = frame[i];
        tx_head = (uint8_t)((tx_head + 1) & (TX_SIZE - 1));
    }
    UCSR0B |= _BV(UDRIE0);
}
