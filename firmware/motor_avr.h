/* motor_avr.h: the hardware half of the motor subsystem on the ATmega328P:
 * the direction pins of pins_atmega328p.h and Timer1 in CTC mode giving the
 * 1 kHz tick that calls motor_tick(). AVR only. */
#ifndef MOTOR_AVR_H
#define MOTOR_AVR_H

#include "motor.h"

/* Pins to outputs, all low; start the 1 kHz tick for m. */
void motor_hw_init(motor_t *m);
/* The arm's LED. */
void motor_hw_led(uint8_t on);

#endif
