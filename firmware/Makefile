# pickcell firmware: AVR build, host unit tests, simavr harness.
#   make            firmware/build/pickcell.elf and .hex, prints flash/RAM use
#   make test       host unit tests of proto_ and motor_ (gcc), reading
#                   ../tests/vectors/protocol.txt
#   make sim        firmware/build/pickcell-sim, the simavr harness, and the
#                   emulator-only test build pickcell-hangtest.elf
#   make all-tests  all three
#   make flash PORT=/dev/ttyACM0   flash an Arduino Uno with avrdude (not run by tests)
MCU      ?= atmega328p
F_CPU    ?= 16000000UL
BUILD    ?= build
AVR_CC   ?= avr-gcc
OBJCOPY  ?= avr-objcopy
AVR_SIZE ?= avr-size
HOST_CC  ?= gcc
PORT     ?= /dev/ttyACM0

SRC      := main.c uart.c proto.c motor.c motor_avr.c wdt.c latch.c latch_avr.c
HDR      := $(wildcard *.h)
CFLAGS   := -std=c99 -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -Wall -Wextra -Werror \
            -ffunction-sections -fdata-sections
LDFLAGS  := -Wl,--gc-sections
HOST_CFLAGS := -std=c99 -Wall -Wextra -Werror -Wno-format-truncation -O1 -g -fsanitize=address,undefined -I.
SIM_CFLAGS  := -std=gnu99 -Wall -Wextra -Werror -O2 -I. $(shell pkg-config --cflags simavr 2>/dev/null) -I/usr/include/simavr
SIM_LIBS    := -lsimavrparts -lsimavr -lelf -lpthread -lutil
VECTORS  ?= ../tests/vectors/protocol.txt

.PHONY: all test sim all-tests clean flash size

all: $(BUILD)/pickcell.hex size

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/pickcell.elf: $(SRC) $(HDR) Makefile | $(BUILD)
	$(AVR_CC) $(CFLAGS) $(SRC) $(LDFLAGS) -o $@

# Test build for the emulator only: LED 1 hangs the main loop, so the tests
# can watch the AVR hardware watchdog reset the chip.
$(BUILD)/pickcell-hangtest.elf: $(SRC) $(HDR) Makefile | $(BUILD)
	$(AVR_CC) $(CFLAGS) -DCONFIG_TEST_HANG_ON_LED $(SRC) $(LDFLAGS) -o $@

$(BUILD)/pickcell.hex: $(BUILD)/pickcell.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

# Flash (.text + .data) and RAM (.data + .bss) against the ATmega328P's
# 32768 bytes of flash (less a 512-byte bootloader) and 2048 bytes of RAM.
size: $(BUILD)/pickcell.elf
	@$(AVR_SIZE) -A $< | awk '\
	  /^\.text/ {t=$$2} /^\.data/ {d=$$2} /^\.bss/ {b=$$2} /^\.noinit/ {n=$$2} \
	  END { f=t+d; r=d+b+n; \
	    printf "pickcell.elf: flash %d of 32256 bytes (%.1f%%), RAM %d of 2048 bytes (%.1f%%) static\n", f, 100*f/32256, r, 100*r/2048; \
	    if (f > 32256*0.75 || r > 2048*0.75) { print "firmware too big: less than 25% room left"; exit 1 } }'

$(BUILD)/test_proto: test/test_proto.c test/vectors.c test/vectors.h test/port_host.c test/port_host.h proto.c motor.c latch.c $(HDR) | $(BUILD)
	$(HOST_CC) $(HOST_CFLAGS) test/test_proto.c test/vectors.c test/port_host.c proto.c motor.c latch.c -o $@

$(BUILD)/test_motor: test/test_motor.c test/port_host.c test/port_host.h motor.c latch.c $(HDR) | $(BUILD)
	$(HOST_CC) $(HOST_CFLAGS) test/test_motor.c test/port_host.c motor.c latch.c -o $@

test: $(BUILD)/test_proto $(BUILD)/test_motor
	$(BUILD)/test_motor
	$(BUILD)/test_proto $(VECTORS)

$(BUILD)/pickcell-sim: sim/harness.c pins_atmega328p.h config.h | $(BUILD)
	$(HOST_CC) $(SIM_CFLAGS) sim/harness.c -o $@ $(SIM_LIBS)

sim: $(BUILD)/pickcell-sim $(BUILD)/pickcell.elf $(BUILD)/pickcell-hangtest.elf

all-tests: all test sim

flash: $(BUILD)/pickcell.hex
	avrdude -p $(MCU) -c arduino -P $(PORT) -b 115200 -U flash:w:$<:i

clean:
	rm -rf $(BUILD)
