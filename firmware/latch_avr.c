/* latch_avr.c: the latch byte in the ATmega328P's EEPROM (see latch.h). */
#include "latch.h"

#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>

/* EEPROM address of the latch byte. */
#define LATCH_ADDR ((uint8_t *)0)

uint8_t latch_port_read(void)
{
    return eeprom_read_byte(LATCH_ADDR);
}

void latch_port_write(uint8_t byte)
{
    uint8_t s;
    /* Wait for an earlier write with interrupts on (the tick and the
     * e-stop byte must not wait 3.4 ms), then start this one with them
     * off: EEMPE and EEPE must follow each other within four cycles. */
    eeprom_busy_wait();
    s = SREG;
    cli();
    eeprom_update_byte(LATCH_ADDR, byte);
    SREG = s;
}
