/* The AVR drivers; each implements part of ../src/hal.h or the main loop's plumbing. */
#ifndef TRACKD_FW_DRIVERS_H
#define TRACKD_FW_DRIVERS_H

#include <stdint.h>

void clock_init(void);
uint32_t millis(void);

void uart_init(void);
/* 1 and the next received byte, or 0 when the RX ring is empty. */
uint8_t uart_getc(uint8_t *byte);
/* 1 while received bytes wait in the RX ring (call with interrupts off to sleep on it). */
uint8_t uart_pending(void);
/* Bytes lost so far (RX ring full + UART overruns), read atomically. */
uint32_t uart_lost(void);

void motors_init(void);
void sonar_init(void);

void twi_init(void);
/* Write n bytes to register reg of device addr; 1 if every byte was acknowledged. */
uint8_t twi_write(uint8_t addr, uint8_t reg, const uint8_t *data, uint8_t n);
/* Read n bytes from register reg on; 1 on success. */
uint8_t twi_read(uint8_t addr, uint8_t reg, uint8_t *data, uint8_t n);

void imu_init(void);
/* Every pass of the main loop: the MPU-6050 build samples and fuses its readings here. */
void imu_poll(uint32_t now);
void servo_init(void);

#endif
