/* wdt.h: the AVR hardware watchdog, so that a hung main loop resets the
 * chip (all pins return to inputs = motors off, then BOOT is sent). This
 * is separate from the protocol watchdog in motor.c, which stops a move
 * when the host falls silent. AVR only. Names avoid avr-libc's wdt_enable /
 * wdt_reset / wdt_disable macros. */
#ifndef WDT_H
#define WDT_H

#include <stdint.h>

/* Start the hardware watchdog with CONFIG_HW_WATCHDOG_MS. */
void wdt_start(void);
/* Main loop is alive. */
void wdt_kick(void);
/* MCUSR as it was at reset (bit WDRF = 0x08 set after a watchdog reset). */
uint8_t wdt_reset_flags(void);

#endif
