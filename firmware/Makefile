# The trackd MCU firmware: ATmega328P at 16 MHz (Arduino Uno/Nano), bare avr-libc.
#   make              build/trackd-fw.elf and .hex for the MPU-6050 (the paper's IMU), print
#                     avr-size, fail without 25 % headroom
#   make IMU=bno055   the same for a BNO055, in build/bno055/
#   make upload PORT=/dev/ttyUSB0 [BAUD=57600 for a Nano with the old bootloader]
#   make host         build/host/libtrackdfw.so: the same codec and state machine for the tests
#   make clean

MCU      := atmega328p
F_CPU    := 16000000UL
CC       := avr-gcc
OBJCOPY  := avr-objcopy
SIZE     := avr-size
HOSTCC   ?= cc
PORT     ?= /dev/ttyUSB0
BAUD     ?= 115200
PROGRAMMER ?= arduino

# Budget: 25 % headroom on each of the chip's 32 KiB flash and 2 KiB RAM. RAM counts the static
# data (.data + .bss + .noinit) plus STACK_RESERVE bytes kept for the stack and its interrupts.
FLASH_BYTES   := 32768
RAM_BYTES     := 2048
STACK_RESERVE := 384

# The IMU: mpu6050 (the paper's part, fused on the chip by src/fusion.c) or bno055 (fuses on its
# own). The default builds into build/, another choice into build/<imu>/.
IMU_CHOICES := mpu6050 bno055
IMU      ?= mpu6050
ifeq ($(filter $(IMU),$(IMU_CHOICES)),)
$(error IMU=$(IMU) is not a supported IMU; use IMU=mpu6050 (the default) or IMU=bno055)
endif

WARN     := -Wall -Wextra -Werror
CORE_SRC := src/codec.c src/proto.c src/arm.c
IMU_SRC_mpu6050 := avr/imu_mpu6050.c src/fusion.c
IMU_SRC_bno055  := avr/imu_bno055.c
AVR_SRC  := $(CORE_SRC) avr/main.c avr/clock.c avr/uart.c avr/motors.c avr/sonar.c avr/twi.c avr/servo.c $(IMU_SRC_$(IMU))
HOST_SRC := $(CORE_SRC) src/fusion.c host/host_hal.c
HEADERS  := $(wildcard src/*.h avr/*.h)

AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu11 $(WARN) -ffunction-sections -fdata-sections -g \
	'-DFW_ID="trackd-fw 1.0 $(IMU)"'
AVR_LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections

BUILD := build$(if $(filter mpu6050,$(IMU)),,/$(IMU))
ELF   := $(BUILD)/trackd-fw.elf
HEX   := $(BUILD)/trackd-fw.hex
LIB   := build/host/libtrackdfw.so

.PHONY: all size host upload clean

all: $(HEX) size

$(ELF): $(AVR_SRC) $(HEADERS) Makefile
	@mkdir -p $(BUILD)
	$(CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ $(AVR_SRC)

$(HEX): $(ELF)
	$(OBJCOPY) -O ihex -R .eeprom $< $@

size: $(ELF)
	@$(SIZE) $(ELF)
	@$(SIZE) -A $(ELF) | awk -v flash_max=$(FLASH_BYTES) -v ram_max=$(RAM_BYTES) -v stack=$(STACK_RESERVE) ' \
	  $$1 == ".text" || $$1 == ".data" { flash += $$2 } \
	  $$1 == ".data" || $$1 == ".bss" || $$1 == ".noinit" { ram += $$2 } \
	  END { \
	    ram_total = ram + stack; \
	    printf "imu: $(IMU)\n"; \
	    printf "flash: %d of %d bytes (%.1f%%); limit %d\n", flash, flash_max, 100 * flash / flash_max, flash_max * 3 / 4; \
	    printf "ram: %d static + %d stack reserve = %d of %d bytes (%.1f%%); limit %d\n", ram, stack, ram_total, ram_max, 100 * ram_total / ram_max, ram_max * 3 / 4; \
	    bad = 0; \
	    if (flash > flash_max * 3 / 4) { print "error: flash leaves under 25% headroom"; bad = 1 } \
	    if (ram_total > ram_max * 3 / 4) { print "error: RAM (static + stack reserve) leaves under 25% headroom"; bad = 1 } \
	    exit bad }'

host: $(LIB)

$(LIB): $(HOST_SRC) $(HEADERS) Makefile
	@mkdir -p build/host
	$(HOSTCC) -std=c11 -O1 -g $(WARN) -fPIC -shared -o $@ $(HOST_SRC) -lm

upload: $(HEX)
	avrdude -p $(MCU) -c $(PROGRAMMER) -P $(PORT) -b $(BAUD) -D -U flash:w:$(HEX):i

clean:
	rm -rf build
