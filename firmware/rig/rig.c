/* trackd-rig: run the firmware's .elf on an emulated ATmega328P with its world on a socket.
 *
 * The Python side (trackd/sim/mcu/rig.py) owns the world. Each request runs the core for a step of
 * emulated time (or until the sonar is triggered, so the echo can answer from the world's
 * present) and is answered with the pins, the servo pulses and the counters. Time in here is
 * the cycle count; --speed real paces it to the wall clock, --speed max runs flat out.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <getopt.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <avr_extint.h>
#include <sim_avr.h>
#include <sim_core.h>
#include <sim_cycle_timers.h>
#include <sim_elf.h>
#include <sim_io.h>
#include <sim_time.h>

#include "rig.h"

#define SPL 0x5D
#define SPH 0x5E
#define MCUSR 0x54
#define DATA_MAX 8192
/* --speed real: a lag beyond this is given up rather than caught up. */
#define SLIP_NS 5000000u

static avr_t *avr;
static void (*core_reset)(avr_t *);
static uint32_t resets, wdt_resets, soft_resets;
static int reset_seen;
static uint16_t sp_min = 0xFFFF;
static int step_done;

static void usage(FILE *f)
{
	fprintf(f,
		"usage: trackd-rig [--ctl-fd N] [--uart pty|ctl] [--link PATH] [--speed real|max]\n"
		"                  [--mcu NAME] [--freq HZ] FIRMWARE.elf\n"
		"  --ctl-fd N     the control channel (a socket to trackd/sim/mcu/rig.py); default 3\n"
		"  --uart pty     USART0 on a pseudo-terminal (its path is printed first), or\n"
		"  --uart ctl     USART0 bytes inside the control channel (tests: exact emulated time)\n"
		"  --link PATH    a symlink to the pty, replaced atomically, removed at exit\n"
		"  --speed real   emulated time follows the wall clock (for a daemon); max: flat out\n");
}

/*
 * Every WDR instruction is an avr_ioctl() that walks the list of I/O modules until one takes it,
 * and the watchdog was registered first, so it sits last: a firmware that kicks the watchdog on
 * every pass of its main loop spends most of its emulation there. Moving it to the front makes
 * the walk one call.
 */
static void watchdog_first(avr_t *a)
{
	avr_io_t **link = &a->io_port;
	while (*link && !((*link)->kind && strcmp((*link)->kind, "watchdog") == 0))
		link = &(*link)->next;
	if (*link && *link != a->io_port) {
		avr_io_t *wd = *link;
		*link = wd->next;
		wd->next = a->io_port;
		a->io_port = wd;
	}
}

static void on_reset(avr_t *a)
{
	resets++;
	reset_seen = 1;
	if (core_reset)
		core_reset(a);
}

static void no_sleep(avr_t *a, avr_cycle_count_t how_long)
{
	/* Sleep costs no wall time here: pacing, where wanted, happens at the step boundary. */
	(void)a;
	(void)how_long;
}

static avr_cycle_count_t step_end(avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)a;
	(void)when;
	(void)param;
	step_done = 1;
	return 0;
}

static int read_full(int fd, void *buf, size_t n)
{
	uint8_t *p = buf;
	while (n) {
		ssize_t r = read(fd, p, n);
		if (r == 0)
			return 0;
		if (r < 0) {
			if (errno == EINTR)
				continue;
			return -1;
		}
		p += r;
		n -= (size_t)r;
	}
	return 1;
}

static int write_full(int fd, const void *buf, size_t n)
{
	const uint8_t *p = buf;
	while (n) {
		ssize_t w = write(fd, p, n);
		if (w < 0) {
			if (errno == EINTR)
				continue;
			return -1;
		}
		p += w;
		n -= (size_t)w;
	}
	return 0;
}

static uint64_t now_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

/* Runs until the step's end or a sonar trigger; returns the events. */
static uint8_t run_step(rig_parts_t *parts, rig_uart_t *uart, uint32_t step_us)
{
	uint8_t events = 0;
	step_done = 0;
	uart_sync_rate(uart);
	avr_cycle_timer_cancel(avr, step_end, NULL);
	avr_cycle_timer_register_usec(avr, step_us, step_end, NULL);
	while (!step_done) {
		int state = avr_run(avr);
		if (state == cpu_Done || state == cpu_Crashed) {
			events |= RIG_EV_CRASHED;
			break;
		}
		uint16_t sp = avr->data[SPL] | (avr->data[SPH] << 8);
		if (sp < sp_min)
			sp_min = sp;
		if (reset_seen) {
			reset_seen = 0;
			events |= RIG_EV_RESET;
			if (avr->data[MCUSR] & 0x08) /* WDRF */
				wdt_resets++;
			/* The reset wiped every cycle timer: the step's end, the UART's pacing, the echo. */
			uart_rearm(uart);
			parts_rearm(parts);
			avr_cycle_timer_register_usec(avr, step_us, step_end, NULL);
		} else if (avr->pc == 0) {
			soft_resets++;
		}
		if (parts_take_trigger(parts)) {
			events |= RIG_EV_TRIGGER;
			break;
		}
	}
	avr_cycle_timer_cancel(avr, step_end, NULL);
	return events;
}

int main(int argc, char **argv)
{
	int ctl = 3, use_pty = 1, real_time = 1;
	const char *link = NULL, *mcu = "atmega328p";
	uint32_t freq = 16000000;
	static const struct option opts[] = {
		{ "ctl-fd", required_argument, 0, 'c' }, { "uart", required_argument, 0, 'u' },
		{ "link", required_argument, 0, 'l' },   { "speed", required_argument, 0, 's' },
		{ "mcu", required_argument, 0, 'm' },    { "freq", required_argument, 0, 'f' },
		{ "help", no_argument, 0, 'h' },         { 0, 0, 0, 0 },
	};
	int c;
	while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
		switch (c) {
		case 'c': ctl = atoi(optarg); break;
		case 'u':
			if (strcmp(optarg, "pty") && strcmp(optarg, "ctl")) {
				fprintf(stderr, "trackd-rig: --uart must be pty or ctl, got %s\n", optarg);
				return 2;
			}
			use_pty = strcmp(optarg, "pty") == 0;
			break;
		case 'l': link = optarg; break;
		case 's':
			if (strcmp(optarg, "real") && strcmp(optarg, "max")) {
				fprintf(stderr, "trackd-rig: --speed must be real or max, got %s\n", optarg);
				return 2;
			}
			real_time = strcmp(optarg, "real") == 0;
			break;
		case 'm': mcu = optarg; break;
		case 'f': freq = (uint32_t)strtoul(optarg, NULL, 10); break;
		case 'h': usage(stdout); return 0;
		default: usage(stderr); return 2;
		}
	}
	if (optind != argc - 1) {
		usage(stderr);
		return 2;
	}
	const char *elf = argv[optind];
	if (access(elf, R_OK)) {
		fprintf(stderr, "trackd-rig: %s: %s; build it with: make -C firmware\n", elf, strerror(errno));
		return 2;
	}
	elf_firmware_t fw;
	memset(&fw, 0, sizeof(fw));
	if (elf_read_firmware(elf, &fw) || fw.flashsize == 0) {
		fprintf(stderr, "trackd-rig: %s: not an AVR firmware ELF (no loadable .text); "
			"build it with: make -C firmware\n", elf);
		return 2;
	}
	avr = avr_make_mcu_by_name(mcu);
	if (!avr) {
		fprintf(stderr, "trackd-rig: simavr knows no MCU named %s\n", mcu);
		return 2;
	}
	avr_init(avr);
	fw.frequency = freq;
	avr_load_firmware(avr, &fw);
	avr->frequency = freq;
	avr->log = LOG_ERROR;
	avr->sleep = no_sleep;
	watchdog_first(avr);
	/* INT0/INT1 share PD2/PD3 with BIN1/BIN2. simavr 1.6 "strictly" emulates their low-level
	 * trigger by polling the pin on every cycle while it is low, interrupt enabled or not: a
	 * motor direction pin held low made the emulation over twice as slow. Edge mode suffices
	 * (the firmware uses neither interrupt). */
	avr_extint_set_strict_lvl_trig(avr, 0, 0);
	avr_extint_set_strict_lvl_trig(avr, 1, 0);
	core_reset = avr->reset;
	avr->reset = on_reset;
	signal(SIGPIPE, SIG_IGN);

	rig_parts_t *parts = parts_init(avr);
	rig_uart_t *uart = uart_init(avr, use_pty, link);
	if (!parts || !uart) {
		fprintf(stderr, "trackd-rig: %s has no USART0 or TWI in this simavr\n", mcu);
		return 2;
	}
	printf("%s\n", use_pty ? uart_pty_name(uart) : "ctl");
	fflush(stdout);

	static uint8_t data[DATA_MAX];
	uint64_t wall0 = 0, emu_ns = 0;
	uint32_t lag_us = 0;
	for (;;) {
		rig_req_t req;
		int r = read_full(ctl, &req, sizeof(req));
		if (r <= 0)
			break; /* the Python side went away: so do we */
		if (req.n_uart) {
			if (req.n_uart > DATA_MAX || read_full(ctl, data, req.n_uart) <= 0)
				break;
			uart_queue(uart, data, req.n_uart);
		}
		if (req.op == RIG_OP_QUIT)
			break;
		rig_out_t out;
		memset(&out, 0, sizeof(out));
		out.op = req.op;
		size_t n_data = 0;
		if (req.op == RIG_OP_READ) {
			uint32_t end = (uint32_t)req.addr + req.len;
			if (end > (uint32_t)avr->ramend + 1u || req.len > DATA_MAX)
				end = req.addr;
			n_data = end - req.addr;
			memcpy(data, avr->data + req.addr, n_data);
		} else if (req.op == RIG_OP_WATCHDOG) {
			/* What simavr's watchdog does when it times out, on request: a test need not
			 * wedge the firmware (which never wedges) to see how it reports the reset. */
			avr_reset(avr);
			avr->data[MCUSR] |= 0x08; /* WDRF */
			reset_seen = 0;
			wdt_resets++;
			uart_rearm(uart);
			parts_rearm(parts);
			out.events = RIG_EV_RESET;
		} else if (req.op == RIG_OP_STEP) {
			parts_set_inputs(parts, &req);
			avr_cycle_count_t start = avr->cycle;
			out.events = run_step(parts, uart, req.step_us);
			emu_ns += avr_cycles_to_nsec(avr, avr->cycle - start);
			if (use_pty)
				uart_poll_pty(uart);
			else
				n_data = uart_take_tx(uart, data, DATA_MAX);
			if (real_time) {
				uint64_t t = now_ns();
				if (!wall0)
					wall0 = t - emu_ns;
				uint64_t due = wall0 + emu_ns;
				if (due > t) {
					struct timespec ts = { (time_t)(due / 1000000000u), (long)(due % 1000000000u) };
					clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL);
					lag_us = 0;
				} else {
					lag_us = (uint32_t)((t - due) / 1000);
					/* Behind (the host machine stalled us): slip instead of racing to catch up,
					 * which would squeeze the firmware's timers against the host's. */
					if (t - due > SLIP_NS)
						wall0 += t - due;
				}
			}
		}
		uint8_t *d = avr->data;
		out.cycle = avr->cycle;
		out.ocr0a = d[0x47];
		out.ocr0b = d[0x48];
		out.tccr0a = d[0x44];
		out.portd = d[0x2B];
		out.ddrd = d[0x2A];
		out.portb = d[0x25];
		out.ddrb = d[0x24];
		out.mcusr = d[MCUSR];
		parts_servo_us(parts, out.servo_us);
		out.resets = resets;
		out.wdt_resets = wdt_resets;
		out.soft_resets = soft_resets;
		out.uart_dropped = uart_dropped(uart);
		out.uart_queued = uart_queued(uart);
		out.triggers = parts_triggers(parts);
		out.lag_us = lag_us;
		out.sp_min = sp_min;
		out.twi_naks = parts_naks(parts);
		out.n_data = (uint16_t)n_data;
		if (write_full(ctl, &out, sizeof(out)) || write_full(ctl, data, n_data))
			break;
	}
	uart_close(uart);
	return 0;
}
