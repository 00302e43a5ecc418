/* The parts on the board: HC-SR04 on PB1/PB0; the IMU (BNO055 or MPU-6050) and the PCA9685 on the
 * TWI bus. Both IMUs sit on the bus; each firmware build talks to its own. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <avr_ioport.h>
#include <avr_twi.h>
#include <sim_cycle_timers.h>
#include <sim_irq.h>
#include <sim_time.h>

#include "rig.h"

#define BNO055_ADDR (0x28 << 1)
#define PCA9685_ADDR (0x40 << 1)
#define MPU6050_ADDR (0x68 << 1)
/* HC-SR04: echo rises this long after TRIG falls (the part sends its 40 kHz burst first). */
#define ECHO_DELAY_US 460
#define TRIG_MIN_US 10

typedef struct i2c_dev {
	uint8_t addr;
	uint8_t present;
	uint8_t selected;
	uint8_t index;   /* bytes written in this transaction */
	uint8_t ptr;     /* register pointer */
	uint8_t regs[256];
} i2c_dev_t;

struct rig_parts {
	avr_t *avr;
	avr_irq_t *twi_in;    /* to the MCU's TWI */
	avr_irq_t *echo_pin;  /* PB0 input */
	avr_irq_t *self_irq;  /* our TWI listener */
	i2c_dev_t bno, pca, mpu;
	int16_t euler[3];
	float accel_g[3], gyro_dps[3], temp_c;
	avr_cycle_count_t trig_rise;
	int trig_high;
	int trig_pending;     /* fell; waiting for the world's answer */
	int echo_busy;
	uint32_t echo_us;
	uint32_t triggers;
	uint16_t naks;
	int trace;
	avr_twi_t *twi;
	avr_io_write_t twcr_write;
	void *twcr_param;
};

static void bno_reset(i2c_dev_t *d)
{
	memset(d->regs, 0, sizeof(d->regs));
	d->regs[0x00] = 0xA0; /* CHIP_ID */
	d->regs[0x01] = 0xFB; /* ACC_ID */
	d->regs[0x02] = 0x32; /* MAG_ID */
	d->regs[0x03] = 0x0F; /* GYR_ID */
	d->regs[0x36] = 0x0F; /* ST_RESULT: all self-tests passed */
	d->regs[0x3D] = 0x00; /* OPR_MODE: CONFIG */
}

static void mpu_reset(i2c_dev_t *d)
{
	memset(d->regs, 0, sizeof(d->regs));
	d->regs[0x6B] = 0x40; /* PWR_MGMT_1: SLEEP after power-up */
	d->regs[0x75] = 0x68; /* WHO_AM_I */
}

static int16_t saturate16(float v)
{
	float r = v < 0 ? v - 0.5f : v + 0.5f;
	return r >= 32767.0f ? 32767 : r <= -32768.0f ? -32768 : (int16_t)r;
}

/* ACCEL_XOUT_H (0x3B) .. GYRO_ZOUT_L (0x48), big-endian, at the ranges ACCEL_CONFIG and
 * GYRO_CONFIG select; asleep, the chip measures nothing new and the registers hold still. */
static int16_t mpu_sample(rig_parts_t *p, uint8_t reg)
{
	const uint8_t *r = p->mpu.regs;
	int word = (reg - 0x3B) / 2;
	if (word < 3)
		return saturate16(p->accel_g[word] * (16384 >> ((r[0x1C] >> 3) & 3)));
	if (word == 3)
		return saturate16((p->temp_c - 36.53f) * 340.0f); /* the register map's formula */
	return saturate16(p->gyro_dps[word - 4] * (131.0f / (1 << ((r[0x1B] >> 3) & 3))));
}

static void mpu_latch(rig_parts_t *p)
{
	/* The data registers are a snapshot at the sample clock; the rig refreshes them each step. */
	i2c_dev_t *d = &p->mpu;
	if (d->regs[0x6B] & 0x40)
		return;
	for (uint8_t reg = 0x3B; reg < 0x49; reg += 2) {
		int16_t v = mpu_sample(p, reg);
		d->regs[reg] = (uint8_t)((uint16_t)v >> 8);
		d->regs[reg + 1] = (uint8_t)(v & 0xFF);
	}
}

static void mpu_write(i2c_dev_t *d, uint8_t reg, uint8_t v)
{
	if (reg == 0x6B && (v & 0x80)) { /* PWR_MGMT_1.DEVICE_RESET */
		mpu_reset(d);
		return;
	}
	if ((reg >= 0x3B && reg <= 0x60) || reg == 0x75)
		return; /* read-only */
	d->regs[reg] = v;
}

static void pca_reset(i2c_dev_t *d)
{
	memset(d->regs, 0, sizeof(d->regs));
	d->regs[0x00] = 0x11; /* MODE1: SLEEP | ALLCALL */
	d->regs[0x01] = 0x04; /* MODE2: OUTDRV */
	d->regs[0xFE] = 0x1E; /* PRE_SCALE: 200 Hz */
	for (int n = 0; n < 16; n++)
		d->regs[0x06 + 4 * n + 3] = 0x10; /* LEDn_OFF_H: full off */
}

static uint8_t bno_read(rig_parts_t *p, uint8_t reg)
{
	i2c_dev_t *d = &p->bno;
	if (reg >= 0x1A && reg <= 0x1F) {
		/* Fusion output only in a fusion mode (0x08..0x0C), as on the chip. */
		if ((d->regs[0x3D] & 0x0F) < 0x08)
			return 0;
		int16_t v = p->euler[(reg - 0x1A) / 2];
		return (reg & 1) ? (uint8_t)((uint16_t)v >> 8) : (uint8_t)(v & 0xFF);
	}
	if (reg == 0x39) /* SYS_STATUS: 5 = fusion algorithm running, 0 = idle */
		return (d->regs[0x3D] & 0x0F) >= 0x08 ? 5 : 0;
	if (reg == 0x35) /* CALIB_STAT: fully calibrated */
		return 0xFF;
	return d->regs[reg];
}

static void bno_write(i2c_dev_t *d, uint8_t reg, uint8_t v)
{
	if (reg == 0x3F && (v & 0x20)) { /* SYS_TRIGGER.RST_SYS */
		bno_reset(d);
		return;
	}
	if (reg <= 0x06 || (reg >= 0x08 && reg <= 0x3A && reg != 0x3B))
		return; /* read-only on the chip */
	d->regs[reg] = v;
}

static void pca_write(i2c_dev_t *d, uint8_t reg, uint8_t v)
{
	if (reg == 0xFE) { /* PRE_SCALE: only written while asleep, minimum 3 */
		if (d->regs[0x00] & 0x10)
			d->regs[0xFE] = v < 3 ? 3 : v;
		return;
	}
	if (reg >= 0xFA && reg <= 0xFD) { /* ALL_LED_ON/OFF */
		for (int n = 0; n < 16; n++)
			d->regs[0x06 + 4 * n + (reg - 0xFA)] = v;
		return;
	}
	if (reg == 0x00)
		v &= 0x7F; /* RESTART reads back 0 here: PWM restarts at once */
	d->regs[reg] = v;
}

static uint8_t dev_read(rig_parts_t *p, i2c_dev_t *d)
{
	uint8_t v = d == &p->bno ? bno_read(p, d->ptr) : d->regs[d->ptr];
	/* The BNO055 and the MPU-6050 always auto-increment; the PCA9685 only with MODE1.AI. */
	if (d != &p->pca || (d->regs[0x00] & 0x20))
		d->ptr++;
	return v;
}

static void dev_write(rig_parts_t *p, i2c_dev_t *d, uint8_t v)
{
	if (d->index++ == 0) {
		d->ptr = v;
		return;
	}
	if (d == &p->bno)
		bno_write(d, d->ptr, v);
	else if (d == &p->mpu)
		mpu_write(d, d->ptr, v);
	else
		pca_write(d, d->ptr, v);
	if (d != &p->pca || (d->regs[0x00] & 0x20))
		d->ptr++;
}

static void twi_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	rig_parts_t *p = param;
	avr_twi_msg_irq_t v;
	v.u.v = value;
	i2c_dev_t *devs[3] = { &p->bno, &p->pca, &p->mpu };
	if (p->trace)
		fprintf(stderr, "twi %llu msg %02x addr %02x data %02x\n", (unsigned long long)p->avr->cycle,
			v.u.twi.msg, v.u.twi.addr, v.u.twi.data);

	if (v.u.twi.msg & TWI_COND_STOP)
		for (int i = 0; i < 3; i++)
			devs[i]->selected = 0;
	if (v.u.twi.msg & TWI_COND_START) {
		int acked = 0;
		for (int i = 0; i < 3; i++) {
			i2c_dev_t *d = devs[i];
			d->selected = 0;
			if ((v.u.twi.addr & 0xFE) == d->addr && d->present) {
				d->selected = v.u.twi.addr;
				d->index = 0;
				acked = 1;
				avr_raise_irq(p->twi_in, avr_twi_irq_msg(TWI_COND_ACK, d->selected, 1));
			}
		}
		if (!acked)
			p->naks++;
	}
	for (int i = 0; i < 3; i++) {
		i2c_dev_t *d = devs[i];
		if (!d->selected)
			continue;
		if (v.u.twi.msg & TWI_COND_WRITE) {
			avr_raise_irq(p->twi_in, avr_twi_irq_msg(TWI_COND_ACK, d->selected, 1));
			dev_write(p, d, v.u.twi.data);
		}
		if (v.u.twi.msg & TWI_COND_READ)
			avr_raise_irq(p->twi_in, avr_twi_irq_msg(TWI_COND_READ, d->selected, dev_read(p, d)));
	}
}

static avr_cycle_count_t echo_fall(avr_t *avr, avr_cycle_count_t when, void *param)
{
	(void)avr;
	(void)when;
	rig_parts_t *p = param;
	avr_raise_irq(p->echo_pin, 0);
	p->echo_busy = 0;
	return 0;
}

static avr_cycle_count_t echo_rise(avr_t *avr, avr_cycle_count_t when, void *param)
{
	(void)when;
	rig_parts_t *p = param;
	avr_raise_irq(p->echo_pin, 1);
	avr_cycle_timer_register_usec(avr, p->echo_us, echo_fall, p);
	return 0;
}

static void trig_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	rig_parts_t *p = param;
	avr_t *avr = p->avr;
	if (value && !p->trig_high) {
		p->trig_high = 1;
		p->trig_rise = avr->cycle;
	} else if (!value && p->trig_high) {
		p->trig_high = 0;
		/* A pulse too short, or one during a measurement, is ignored, as by the part. */
		if (!p->echo_busy && !p->trig_pending &&
		    avr->cycle - p->trig_rise >= avr_usec_to_cycles(avr, TRIG_MIN_US)) {
			p->trig_pending = 1;
			p->triggers++;
		}
	}
}

/*
 * Two fixes to simavr 1.6's TWI master, on the way into its TWCR write handler. First, it answers SLA+W with TWSR 0x28 (data ACK) instead of 0x18 (SLA+W ACK) whenever TWDR
 * was written before TWCR, which is how every master sends the address: the write latch flag
 * set by that TWDR write is taken for a data byte. Clearing it just before the address phase
 * gives the status the datasheet (and the firmware's driver) expects.
 */
static void twcr_fix(avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
	rig_parts_t *p = param;
	avr_twi_t *t = p->twi;
	uint8_t st = t->state;
	if ((st & TWI_COND_START) && !(st & (TWI_COND_ADDR | TWI_COND_SLAVE)) && (v & 0x80) && !(v & 0x30))
		t->state &= (uint8_t)~TWI_COND_WRITE;
	if (p->trace)
		fprintf(stderr, "twcr %llu write %02x state %02x twsr %02x\n", (unsigned long long)avr->cycle, v, st,
			avr->data[p->twi->r_twsr]);
	p->twcr_write(avr, addr, v, p->twcr_param);
	/* TWINT is declared sticky in simavr 1.6, so writing one never clears it and a polling
	 * master sees its previous status at once. Writing one clears it on the chip: do that here
	 * (the next status arrives on a cycle timer, so it is never lost). */
	if (v & 0x80)
		avr_regbit_clear(avr, t->twi.raised);
}

static avr_twi_t *find_twi(avr_t *avr)
{
	for (avr_io_t *io = avr->io_port; io; io = io->next)
		if (io->kind && strcmp(io->kind, "twi") == 0)
			return (avr_twi_t *)io;
	return NULL;
}

rig_parts_t *parts_init(avr_t *avr)
{
	rig_parts_t *p = calloc(1, sizeof(*p));
	if (!p)
		return NULL;
	p->avr = avr;
	p->bno.addr = BNO055_ADDR;
	p->pca.addr = PCA9685_ADDR;
	p->mpu.addr = MPU6050_ADDR;
	p->bno.present = p->pca.present = p->mpu.present = 1;
	p->trace = getenv("TRACKD_RIG_TRACE") != NULL;
	bno_reset(&p->bno);
	mpu_reset(&p->mpu);
	pca_reset(&p->pca);

	p->twi = find_twi(avr);
	if (!p->twi) {
		free(p);
		return NULL;
	}
	int io = AVR_DATA_TO_IO(p->twi->r_twcr);
	p->twcr_write = avr->io[io].w.c;
	p->twcr_param = avr->io[io].w.param;
	avr->io[io].w.c = twcr_fix;
	avr->io[io].w.param = p;

	static const char *names[2] = { "8>parts.out", "32<parts.in" };
	p->self_irq = avr_alloc_irq(&avr->irq_pool, 0, 2, names);
	avr_irq_register_notify(p->self_irq + TWI_IRQ_OUTPUT, twi_hook, p);
	avr_connect_irq(p->self_irq + TWI_IRQ_INPUT, avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT));
	avr_connect_irq(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT), p->self_irq + TWI_IRQ_OUTPUT);
	p->twi_in = p->self_irq + TWI_IRQ_INPUT;

	p->echo_pin = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1), trig_hook, p);
	return p;
}

void parts_set_inputs(rig_parts_t *p, const rig_req_t *req)
{
	p->bno.present = p->mpu.present = (req->flags & RIG_IN_IMU_OK) != 0;
	p->pca.present = (req->flags & RIG_IN_ARM_OK) != 0;
	memcpy(p->euler, req->euler, sizeof(p->euler));
	memcpy(p->accel_g, req->accel_g, sizeof(p->accel_g));
	memcpy(p->gyro_dps, req->gyro_dps, sizeof(p->gyro_dps));
	p->temp_c = req->temp_c;
	mpu_latch(p);
	if (p->trig_pending) {
		p->trig_pending = 0;
		if (req->echo_us) {
			p->echo_busy = 1;
			p->echo_us = req->echo_us;
			avr_cycle_timer_register_usec(p->avr, ECHO_DELAY_US, echo_rise, p);
		}
	}
}

void parts_rearm(rig_parts_t *p)
{
	/* A reset cancelled the echo's timers: the pin returns low and the part is idle again. */
	if (p->echo_busy) {
		avr_raise_irq(p->echo_pin, 0);
		p->echo_busy = 0;
	}
	p->trig_pending = 0;
}

int parts_take_trigger(rig_parts_t *p)
{
	return p->trig_pending;
}

void parts_servo_us(rig_parts_t *p, uint16_t out[6])
{
	const uint8_t *r = p->pca.regs;
	uint32_t prescale = r[0xFE];
	for (int n = 0; n < 6; n++) {
		const uint8_t *led = r + 0x06 + 4 * n;
		uint32_t on = led[0] | ((led[1] & 0x0F) << 8);
		uint32_t off = led[2] | ((led[3] & 0x0F) << 8);
		uint32_t counts;
		if ((r[0x00] & 0x10) || (led[3] & 0x10))
			counts = 0; /* asleep or full off */
		else if (led[1] & 0x10)
			counts = 4096; /* full on */
		else
			counts = (off - on) & 0x0FFF;
		/* 25 MHz oscillator: one count is (prescale + 1) / 25 us. */
		uint32_t us = counts * (prescale + 1) / 25;
		out[n] = us > 0xFFFF ? 0xFFFF : (uint16_t)us;
	}
}

uint32_t parts_triggers(rig_parts_t *p)
{
	return p->triggers;
}

uint16_t parts_naks(rig_parts_t *p)
{
	return p->naks;
}
