/*
 * What the protocol core needs from the board. The AVR build implements it with the drivers in
 * firmware/avr/; the host build (firmware/host/) with recording stubs the tests drive.
 * The core calls these only from the main loop, never from an interrupt.
 */
#ifndef TRACKD_FW_HAL_H
#define TRACKD_FW_HAL_H

#include <stdint.h>

/* Queue one complete wire frame (COBS-encoded, with its final 0x00) for the UART. */
void hal_tx(const uint8_t *frame, uint8_t n);

/* Both tracks, in thousandths of full speed, -1000..1000 (already range-checked); 0 stops. */
void hal_motors(int16_t left, int16_t right);

/* Drive arm joint 0..5 to `tenths` of a degree, 0..1800. Returns 1 if the servo driver
 * acknowledged the write, 0 on a NACK or bus timeout (fault code 6). */
uint8_t hal_servo(uint8_t joint, uint16_t tenths);

/* One attitude reading in hundredths of a degree, already in the protocol's ranges and signs
 * (yaw -18000..17999 counter-clockwise positive, pitch -9000..9000 nose up, roll
 * -18000..17999 right side down). Returns 0 when the IMU gave no reading. */
uint8_t hal_imu_read(int16_t *yaw, int16_t *pitch, int16_t *roll);

#define HAL_SONAR_NONE 0   /* no ping was in flight (the first period of a session) */
#define HAL_SONAR_ANSWER 1 /* *mm holds the distance, or 0xFFFF for no echo */
#define HAL_SONAR_SILENT 2 /* the echo line never rose: the sensor did not answer */

/* Collect the outcome of the ping fired at the previous call (*t_ping = when it was fired) and
 * fire the next one. Called once per sonar period. */
uint8_t hal_sonar_cycle(uint32_t now, uint16_t *mm, uint32_t *t_ping);

#endif
