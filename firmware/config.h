/* config.h: the firmware's build options and limits in one place (GRBL style).
 * Every number the protocol publishes (HELLO reply) comes from here, so the
 * host learns the device's limits instead of assuming them.
 * Host-compilable: no <avr/...> headers. */
#ifndef CONFIG_H
#define CONFIG_H

/* CPU clock of the ATmega328P board, Hz (Arduino Uno class). */
#ifndef F_CPU
#define F_CPU 16000000UL
#endif

/* Serial line, bits per second, 8N1 (PROTOCOL.md default). */
#define CONFIG_BAUD 115200UL

/* Firmware version reported in BOOT and HELLO (no spaces). */
#define CONFIG_FW_VERSION "0.1.0"

/* Protocol version and number of motors (PROTOCOL.md). */
#define CONFIG_PROTOCOL_VERSION 1
#define CONFIG_MOTORS 5

/* Longest single motor run a MOVE may ask for, ms (ERR 4 RANGE above). */
#define CONFIG_MAX_MOVE_MS 10000

/* Protocol watchdog: while a move runs, no valid request for this many ms
 * switches every motor off and latches FAULT WATCHDOG. */
#define CONFIG_WATCHDOG_MS 500

/* Motor tick rate, Hz: durations are counted in ticks of 1 ms. */
#define CONFIG_TICK_HZ 1000

/* Longest line including the '\n' (PROTOCOL.md). */
#define CONFIG_LINE_MAX 96

/* Serial ring buffers, bytes (powers of two). */
#define CONFIG_RX_BUFFER 128
#define CONFIG_TX_BUFFER 128

/* AVR hardware watchdog period for a hung main loop, ms; one of the
 * periods avr-libc offers (15, 30, 60, 120, 250, 500, 1000, 2000). */
#define CONFIG_HW_WATCHDOG_MS 250

#endif
