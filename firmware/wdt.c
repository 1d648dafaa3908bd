/* wdt.c: hardware watchdog (see wdt.h). */
#include "wdt.h"

#include <avr/io.h>
#include <avr/wdt.h>

#include "config.h"

#if CONFIG_HW_WATCHDOG_MS == 15
#define WDT_PERIOD WDTO_15MS
#elif CONFIG_HW_WATCHDOG_MS == 30
#define WDT_PERIOD WDTO_30MS
#elif CONFIG_HW_WATCHDOG_MS == 60
#define WDT_PERIOD WDTO_60MS
#elif CONFIG_HW_WATCHDOG_MS == 120
#define WDT_PERIOD WDTO_120MS
#elif CONFIG_HW_WATCHDOG_MS == 250
#define WDT_PERIOD WDTO_250MS
#elif CONFIG_HW_WATCHDOG_MS == 500
#define WDT_PERIOD WDTO_500MS
#elif CONFIG_HW_WATCHDOG_MS == 1000
#define WDT_PERIOD WDTO_1S
#elif CONFIG_HW_WATCHDOG_MS == 2000
#define WDT_PERIOD WDTO_2S
#else
#error "CONFIG_HW_WATCHDOG_MS must be a period the AVR watchdog offers"
#endif

static uint8_t mcusr_at_reset __attribute__((section(".noinit")));

/* Runs before main (avr-libc .init3): after a watchdog reset the watchdog
 * stays on with its shortest period, so switch it off first thing. */
void wdt_early(void) __attribute__((naked, used, section(".init3")));
void wdt_early(void)
{
    mcusr_at_reset = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

void wdt_start(void)
{
    wdt_enable(WDT_PERIOD);
}

void wdt_kick(void)
{
    wdt_reset();
}

uint8_t wdt_reset_flags(void)
{
    return mcusr_at_reset;
}
