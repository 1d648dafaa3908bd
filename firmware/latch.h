/* latch.h: the latched ESTOP / FAULT state kept across chip resets
 * (PROTOCOL.md: only RESET clears the latch; a brown-out, the AVR watchdog
 * or the DTR auto-reset of an Uno must not). One byte of non-volatile
 * memory behind two port functions, supplied by latch_avr.c (EEPROM) on
 * the chip and by the host tests (an array), so this and its callers stay
 * free of <avr/...> headers. proto_init() restores the latch at boot and
 * proto_poll() (main loop, never an interrupt) writes it when it changed. */
#ifndef LATCH_H
#define LATCH_H

#include <stdint.h>

#include "motor.h"

/* The stored byte. An erased EEPROM (0xFF) is "not latched"; any byte
 * that is none of these three is taken as FAULT (the safe reading). */
#define LATCH_NONE 0xFF
#define LATCH_ESTOP 0x45 /* 'E' */
#define LATCH_FAULT 0x46 /* 'F' */

/* --- supplied by the port (latch_avr.c, or the host tests) --- */
/* The stored byte. */
uint8_t latch_port_read(void);
/* Store a byte (main loop only). */
void latch_port_write(uint8_t byte);

/* --- the logic --- */
/* The state a stored byte means: MOTOR_IDLE, MOTOR_ESTOP or MOTOR_FAULT. */
motor_state_t latch_decode(uint8_t byte);
/* The byte to store for a device state (IDLE and MOVING: LATCH_NONE). */
uint8_t latch_encode(motor_state_t st);

#endif
