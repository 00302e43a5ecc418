/* The wiring of docs/firmware.md (Arduino Uno/Nano, ATmega328P at 16 MHz). */
#ifndef TRACKD_FW_BOARD_H
#define TRACKD_FW_BOARD_H

#include <avr/io.h>

/* TB6612FNG: PWMA D6/PD6 (OC0A), AIN1 D7/PD7, AIN2 D4/PD4; PWMB D5/PD5 (OC0B), BIN1 D2/PD2,
 * BIN2 D3/PD3; STBY D10/PB2, high = enabled. */
#define MOTOR_PWMA PD6
#define MOTOR_AIN1 PD7
#define MOTOR_AIN2 PD4
#define MOTOR_PWMB PD5
#define MOTOR_BIN1 PD2
#define MOTOR_BIN2 PD3
#define MOTOR_STBY PB2

/* HC-SR04: TRIG D9/PB1, ECHO D8/PB0 (ICP1). */
#define SONAR_TRIG PB1
#define SONAR_ECHO PB0

/* On-board LED D13/PB5. */
#define LED PB5

/* I2C (A4 SDA, A5 SCL): the IMU (MPU-6050 at 0x68 with AD0 low, or BNO055 at 0x28), PCA9685 at
 * 0x40. */
#define MPU6050_ADDR 0x68
#define BNO055_ADDR 0x28
#define PCA9685_ADDR 0x40
#define TWI_HZ 400000UL

/* The IMU's signs for another mounting: define MPU_YAW_SIGN, MPU_PITCH_SIGN or MPU_ROLL_SIGN
 * (src/fusion.h) for the MPU-6050, IMU_YAW_SIGN, IMU_PITCH_SIGN or IMU_ROLL_SIGN (src/units.h) for
 * the BNO055, here, as -1 or 1. */

#endif
