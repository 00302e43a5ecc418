/* USART0 and the outside: bytes shift in at the line rate, out to a pty or the control channel.
 *
 * simavr's UART takes bytes as fast as they are pushed and queues 64 of them; a real USART
 * has one byte in the shift register and two in the receive buffer. So the input is paced here
 * (one byte per frame time at the baud rate the firmware set up) and a byte arriving while three
 * are held (shifting in, two unread) is lost and counted, as a data overrun on the chip.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>

#include <avr_uart.h>
#include <sim_cycle_timers.h>
#include <sim_irq.h>

#include "rig.h"

#define QUEUE_MAX (1 << 16)
#define TX_MAX 8192
#define UBRR0L 0xC4
#define UBRR0H 0xC5
#define UCSR0A 0xC0
#define UCSR0B 0xC1

struct rig_uart {
	avr_t *avr;
	avr_uart_t *port;
	avr_irq_t *in;
	int master, slave;
	char name[128];
	char link[512];
	uint8_t q[QUEUE_MAX];
	size_t q_head, q_len;
	uint8_t tx[TX_MAX];
	size_t tx_len;
	uint32_t dropped;
	int ticking;
};

static avr_uart_t *find_uart0(avr_t *avr)
{
	for (avr_io_t *io = avr->io_port; io; io = io->next)
		if (io->kind && strcmp(io->kind, "uart") == 0 && ((avr_uart_t *)io)->name == '0')
			return (avr_uart_t *)io;
	return NULL;
}

static avr_cycle_count_t frame_cycles(rig_uart_t *u)
{
	uint8_t *d = u->avr->data;
	uint32_t ubrr = d[UBRR0L] | ((d[UBRR0H] & 0x0F) << 8);
	uint32_t div = (d[UCSR0A] & 0x02) ? 8 : 16; /* U2X0 */
	/* 10 bits a frame (start, 8 data, stop) at F_CPU / (div * (UBRR + 1)) baud. */
	return (avr_cycle_count_t)10 * div * (ubrr + 1);
}

void uart_sync_rate(rig_uart_t *u)
{
	/* simavr 1.6 times a frame only when UBRR is written (a U2X0 set afterwards is missed) and
	 * counts a parity bit that 8N1 has not: the line rate comes from the registers, each step. */
	u->port->cycles_per_byte = frame_cycles(u);
}

static avr_cycle_count_t shift_in(avr_t *avr, avr_cycle_count_t when, void *param)
{
	rig_uart_t *u = param;
	if (u->q_len == 0) {
		u->ticking = 0;
		return 0;
	}
	uart_sync_rate(u);
	uint8_t b = u->q[u->q_head];
	u->q_head = (u->q_head + 1) % QUEUE_MAX;
	u->q_len--;
	int rxen = (avr->data[UCSR0B] & 0x10) != 0;
	/* simavr shows a pushed byte one frame later: one in the "shift register", two buffered. */
	uart_fifo_t *f = &u->port->input;
	unsigned held = ((unsigned)f->write + uart_fifo_fifo_size - f->read) & (uart_fifo_fifo_size - 1);
	if (!rxen || held >= 3)
		u->dropped++;
	else
		avr_raise_irq(u->in, b);
	return when + frame_cycles(u);
}

static void start_ticking(rig_uart_t *u)
{
	if (!u->ticking && u->q_len) {
		u->ticking = 1;
		/* The start bit goes out now; simavr shows the byte one frame later, as the chip would. */
		avr_cycle_timer_register(u->avr, 1, shift_in, u);
	}
}

static void tx_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	rig_uart_t *u = param;
	if (u->tx_len < TX_MAX)
		u->tx[u->tx_len++] = (uint8_t)value;
}

static int open_pty(rig_uart_t *u, const char *link)
{
	u->master = posix_openpt(O_RDWR | O_NOCTTY);
	if (u->master < 0 || grantpt(u->master) || unlockpt(u->master))
		return -1;
	const char *name = ptsname(u->master);
	if (!name)
		return -1;
	snprintf(u->name, sizeof(u->name), "%s", name);
	/* Keep the slave open: no host attached is not a hang-up, and raw mode sticks. */
	u->slave = open(u->name, O_RDWR | O_NOCTTY);
	if (u->slave < 0)
		return -1;
	struct termios t;
	if (tcgetattr(u->slave, &t) == 0) {
		cfmakeraw(&t);
		tcsetattr(u->slave, TCSANOW, &t);
	}
	fcntl(u->master, F_SETFL, fcntl(u->master, F_GETFL) | O_NONBLOCK);
	if (link && *link) {
		char tmp[600];
		snprintf(u->link, sizeof(u->link), "%s", link);
		snprintf(tmp, sizeof(tmp), "%s.%d.tmp", link, (int)getpid());
		unlink(tmp);
		if (symlink(u->name, tmp) || rename(tmp, link))
			return -2;
	}
	return 0;
}

rig_uart_t *uart_init(avr_t *avr, int use_pty, const char *link)
{
	rig_uart_t *u = calloc(1, sizeof(*u));
	if (!u)
		return NULL;
	u->avr = avr;
	u->master = u->slave = -1;
	u->port = find_uart0(avr);
	if (!u->port) {
		free(u);
		return NULL;
	}
	uint32_t flags = 0;
	avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
	flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
	avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
	u->in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), tx_hook, u);
	if (use_pty) {
		int rc = open_pty(u, link);
		if (rc) {
			fprintf(stderr, "trackd-rig: %s: %s; %s\n", rc == -2 ? link : "pty", strerror(errno),
				rc == -2 ? "choose another --link path" : "is /dev/pts mounted?");
			exit(2);
		}
	}
	return u;
}

const char *uart_pty_name(rig_uart_t *u)
{
	return u->name;
}

void uart_queue(rig_uart_t *u, const uint8_t *data, size_t n)
{
	for (size_t i = 0; i < n; i++) {
		if (u->q_len == QUEUE_MAX) {
			u->dropped += (uint32_t)(n - i);
			break;
		}
		u->q[(u->q_head + u->q_len) % QUEUE_MAX] = data[i];
		u->q_len++;
	}
	start_ticking(u);
}

void uart_poll_pty(rig_uart_t *u)
{
	if (u->master < 0)
		return;
	if (u->tx_len) {
		ssize_t w = write(u->master, u->tx, u->tx_len);
		/* Nobody reading (no host attached): like a UART, the rest is simply lost. */
		(void)w;
		u->tx_len = 0;
	}
	/* Read only what the queue can take: the rest waits in the pty (flow control of a sort). */
	uint8_t buf[4096];
	size_t room = QUEUE_MAX - u->q_len;
	if (room == 0)
		return;
	ssize_t n = read(u->master, buf, room < sizeof(buf) ? room : sizeof(buf));
	if (n > 0)
		uart_queue(u, buf, (size_t)n);
}

size_t uart_take_tx(rig_uart_t *u, uint8_t *buf, size_t max)
{
	size_t n = u->tx_len < max ? u->tx_len : max;
	memcpy(buf, u->tx, n);
	memmove(u->tx, u->tx + n, u->tx_len - n);
	u->tx_len -= n;
	return n;
}

void uart_rearm(rig_uart_t *u)
{
	u->ticking = 0;
	start_ticking(u);
}

uint32_t uart_dropped(rig_uart_t *u)
{
	return u->dropped;
}

uint32_t uart_queued(rig_uart_t *u)
{
	return (uint32_t)u->q_len;
}

void uart_close(rig_uart_t *u)
{
	if (u->link[0]) {
		char target[256];
		ssize_t n = readlink(u->link, target, sizeof(target) - 1);
		if (n > 0) {
			target[n] = 0;
			if (strcmp(target, u->name) == 0)
				unlink(u->link);
		}
	}
	if (u->master >= 0)
		close(u->master);
	if (u->slave >= 0)
		close(u->slave);
}
