/* trackd-rig: the firmware's .elf on an emulated ATmega328P, its world over a control channel.
 *
 * The control channel (a socketpair with the Python side, trackd/sim/mcu/rig.py) carries fixed
 * little-endian records; both sides must agree on these layouts byte for byte.
 */
#ifndef TRACKD_RIG_H
#define TRACKD_RIG_H

#include <stdint.h>

#include <sim_avr.h>

enum {
	RIG_OP_STEP = 1, /* run step_us of emulated time (or up to a sonar trigger) */
	RIG_OP_READ = 2, /* read len bytes of data space at addr */
	RIG_OP_QUIT = 3,
	RIG_OP_WATCHDOG = 4, /* reset the chip as its watchdog does: a reset, then MCUSR.WDRF set */
};

/* rig_req.flags */
enum {
	RIG_IN_IMU_OK = 1 << 0,  /* the IMU (the BNO055 and the MPU-6050 alike) answers on the bus */
	RIG_IN_ARM_OK = 1 << 1,  /* the PCA9685 answers on the bus */
};

/* rig_out.events */
enum {
	RIG_EV_TRIGGER = 1 << 0, /* the step ended early: TRIG fell; the next request's echo_us answers it */
	RIG_EV_CRASHED = 1 << 1, /* the core stopped (invalid opcode, sleep with interrupts off) */
	RIG_EV_RESET = 1 << 2,   /* a reset happened during this step */
};

#pragma pack(push, 1)
typedef struct rig_req {
	uint8_t op;
	uint8_t flags;
	uint16_t n_uart;   /* bytes of UART input that follow (control-channel UART only) */
	uint32_t step_us;
	uint32_t echo_us;  /* the answer to a pending trigger: echo pulse width, 0 = no echo */
	int16_t euler[3];  /* BNO055 heading, roll, pitch in 1/16 degree */
	uint16_t addr;     /* RIG_OP_READ */
	uint16_t len;      /* RIG_OP_READ */
	uint16_t reserved;
	/* MPU-6050: what its sensors measure now, noise and bias included (trackd/sim/mcu/rig_world.py);
	 * the rig turns them into register counts at the full-scale ranges the firmware set. */
	float accel_g[3];  /* specific force along x, y, z, in g (1 g up when level and still) */
	float gyro_dps[3]; /* angular rate about x, y, z, degrees per second */
	float temp_c;
} rig_req_t;

typedef struct rig_out {
	uint8_t op;
	uint8_t events;
	uint16_t n_data;   /* bytes that follow: UART output, or the memory read */
	uint64_t cycle;
	uint8_t ocr0a, ocr0b, tccr0a, portd, ddrd, portb, ddrb, mcusr;
	uint16_t servo_us[6];
	uint32_t resets;       /* every reset since start (watchdog ones included) */
	uint32_t wdt_resets;
	uint32_t soft_resets;  /* jumps to address 0 that were no reset (a bad vector, a wild pointer) */
	uint32_t uart_dropped; /* bytes the UART lost: receiver off, or shift register and 2-byte buffer full */
	uint32_t uart_queued;  /* bytes waiting to be shifted into the UART */
	uint32_t triggers;
	uint32_t lag_us;       /* --speed real: how far emulated time trailed the wall clock (over 5 ms: slipped) */
	uint16_t sp_min;       /* lowest stack pointer seen since start */
	uint16_t twi_naks;     /* bus transactions the absent parts did not acknowledge */
} rig_out_t;
#pragma pack(pop)

/* parts.c */
typedef struct rig_parts rig_parts_t;
rig_parts_t *parts_init(avr_t *avr);
void parts_set_inputs(rig_parts_t *p, const rig_req_t *req);
void parts_rearm(rig_parts_t *p); /* after a reset wiped the cycle timers */
int parts_take_trigger(rig_parts_t *p); /* 1 once per TRIG falling edge */
void parts_servo_us(rig_parts_t *p, uint16_t out[6]);
uint32_t parts_triggers(rig_parts_t *p);
uint16_t parts_naks(rig_parts_t *p);

/* uart.c */
typedef struct rig_uart rig_uart_t;
rig_uart_t *uart_init(avr_t *avr, int use_pty, const char *link);
const char *uart_pty_name(rig_uart_t *u);
void uart_queue(rig_uart_t *u, const uint8_t *data, size_t n);
void uart_poll_pty(rig_uart_t *u);              /* pty → input queue, output → pty */
size_t uart_take_tx(rig_uart_t *u, uint8_t *buf, size_t max);
void uart_rearm(rig_uart_t *u);
void uart_sync_rate(rig_uart_t *u);
uint32_t uart_dropped(rig_uart_t *u);
uint32_t uart_queued(rig_uart_t *u);
void uart_close(rig_uart_t *u);

#endif
