/*
 * The trackd MCU firmware for an ATmega328P (Arduino Uno/Nano): boot bookkeeping, the watchdog,
 * the main loop and the status LED. The protocol itself is ../src/proto.c.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "../src/proto.h"
#include "../src/stats.h"
#include "board.h"
#include "drivers.h"

#define RX_BURST 32 /* bytes handled per loop pass, so a flood still lets the timers run */
#define WDT_MAGIC 0x7D5Au

/* Kept across resets (not cleared by the C start-up): the watchdog reset count since power-on. */
static uint32_t wdt_count __attribute__((section(".noinit")));
static uint16_t wdt_magic __attribute__((section(".noinit")));
static uint8_t reset_cause __attribute__((section(".noinit")));

extern uint8_t __heap_start;

/*
 * Paint the RAM above .bss/.noinit with 0xA5 before anything uses the stack, so the emulation rig
 * can find the stack's high-water mark (the lowest byte no longer 0xA5). Runs before the C
 * start-up sets r1 to zero or SP up: plain assembly, no stack, no r1.
 */
void paint_stack(void) __attribute__((naked, used, section(".init1")));
void paint_stack(void)
{
    __asm__ volatile(
        "ldi r30, lo8(__heap_start)\n\t"
        "ldi r31, hi8(__heap_start)\n\t"
        "ldi r24, 0xA5\n\t"
        "ldi r25, hi8(%0)\n"
        "1:\n\t"
        "st Z+, r24\n\t"
        "cpi r30, lo8(%0)\n\t"
        "cpc r31, r25\n\t"
        "brne 1b\n\t" ::"i"(RAMEND + 1)
        : "r24", "r25", "r30", "r31", "memory");
}

/* After a watchdog reset the watchdog stays on at its shortest period: turn it off first. */
void early_boot(void) __attribute__((naked, used, section(".init3")));
void early_boot(void)
{
    reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

static void count_reset(void)
{
    if ((reset_cause & (_BV(PORF) | _BV(BORF))) || wdt_magic != WDT_MAGIC) {
        wdt_count = 0;
        wdt_magic = WDT_MAGIC;
    }
    if (reset_cause & _BV(WDRF)) {
        wdt_count++;
        fw_watchdog_reset_seen(); /* FaultReport 7 in the next session */
    }
    fw_stats.wdt_resets = wdt_count;
}

/* The LED: slow blink waiting for a host, steady in RUNNING, fast blink when stopped. */
static void led(uint32_t now)
{
    uint8_t on;
    switch (fw_state()) {
    case FW_RUNNING:
        on = 1;
        break;
    case FW_AWAITING_HELLO:
        on = (now / 500) & 1;
        break;
    default:
        on = (now / 100) & 1;
        break;
    }
    if (on)
        PORTB |= _BV(LED);
    else
        PORTB &= (uint8_t)~_BV(LED);
}

int main(void)
{
    DDRB |= _BV(LED);
    clock_init();
    uart_init();
    motors_init();
    sonar_init();
    twi_init();
    sei();
    imu_init();
    servo_init();
    fw_init(millis());
    count_reset();
    wdt_enable(WDTO_120MS);
    uint32_t lost_seen = uart_lost();
    for (;;) {
        /* The only place the watchdog is fed: whatever wedges this loop resets the chip. */
        wdt_reset();
        uint32_t now = millis();
        uint8_t byte;
        for (uint8_t i = 0; i < RX_BURST && uart_getc(&byte); i++)
            fw_rx(byte, now);
        uint32_t lost = uart_lost();
        if (lost != lost_seen) {
            lost_seen = lost;
            fw_rx_lost(now);
        }
        imu_poll(now);
        fw_poll(now);
        led(now);
        /* Idle until the next interrupt (the 1 ms tick at the latest, a received byte, the echo):
         * nothing in a pass is due before one. Bytes still in the ring are handled first. */
        set_sleep_mode(SLEEP_MODE_IDLE);
        cli();
        if (!uart_pending()) {
            sleep_enable();
            sei(); /* the instruction after sei runs before any interrupt: no wake-up is lost */
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
