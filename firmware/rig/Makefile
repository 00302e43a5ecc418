# trackd-rig: the firmware on an emulated ATmega328P (libsimavr). Needs gcc and libsimavr-dev.
CC ?= gcc
CFLAGS ?= -O2 -g
CFLAGS += -std=gnu11 -Wall -Wextra -Werror -I/usr/include/simavr
LDLIBS = -lsimavr
BUILD := build
SRC := rig.c parts.c uart.c
RIG := $(BUILD)/trackd-rig

.PHONY: all testfw clean

all: $(RIG)

$(RIG): $(SRC) rig.h Makefile
	@test -f /usr/include/simavr/sim_avr.h || { echo "simavr headers missing: apt-get install libsimavr-dev"; exit 1; }
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -o $@ $(SRC) $(LDLIBS)

# A small program of the rig's own, to test the rig without the real firmware.
testfw: $(BUILD)/testfw.elf

$(BUILD)/testfw.elf: testfw/testfw.c
	@command -v avr-gcc >/dev/null || { echo "avr-gcc missing: apt-get install gcc-avr avr-libc"; exit 1; }
	@mkdir -p $(BUILD)
	avr-gcc -mmcu=atmega328p -DF_CPU=16000000UL -Os -Wall -Wextra -Werror -o $@ $<

clean:
	rm -rf $(BUILD)
