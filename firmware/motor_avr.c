/* motor_avr.c: pins and 1 kHz timer for motor.c (see motor_avr.h). */
#include "motor_avr.h"

#include <avr/interrupt.h>
#include <avr/io.h>

#include "config.h"
#include "pins_atmega328p.h"

static motor_t *tick_motor;

/* Bits of each motor's pins on its port (PORTB, PORTC or PORTD). */
static const uint8_t plus_bits[CONFIG_MOTORS] = PINS_MOTOR_PLUS_BITS;
static const uint8_t minus_bits[CONFIG_MOTORS] = PINS_MOTOR_MINUS_BITS;
static const char ports[] = PINS_MOTOR_PORTS;

uint8_t motor_port_lock(void)
{
    uint8_t s = SREG;
    cli();
    return s;
}

void motor_port_unlock(uint8_t saved)
{
    SREG = saved;
}

void motor_port_apply(const volatile int8_t drive[CONFIG_MOTORS])
{
    uint8_t on_d = 0;
    uint8_t on_b = 0;
    uint8_t on_c = 0;
    uint8_t i;
    uint8_t s = SREG;
    cli();
    for (i = 0; i < CONFIG_MOTORS; i++) {
        uint8_t bit = 0;
        if (drive[i] > 0) {
            bit = (uint8_t)(1 << plus_bits[i]);
        } else if (drive[i] < 0) {
            bit = (uint8_t)(1 << minus_bits[i]);
        }
        if (ports[i] == 'D') {
            on_d |= bit;
        } else if (ports[i] == 'B') {
            on_b |= bit;
        } else {
            on_c |= bit;
        }
    }
    /* Off first, then on: both pins of a motor are never high together. */
    PORTD &= (uint8_t)~(PINS_PORTD_MOTOR_MASK & ~on_d);
    PORTB &= (uint8_t)~(PINS_PORTB_MOTOR_MASK & ~on_b);
    PORTC &= (uint8_t)~(PINS_PORTC_MOTOR_MASK & ~on_c);
    PORTD |= on_d;
    PORTB |= on_b;
    PORTC |= on_c;
    SREG = s;
}

void motor_hw_init(motor_t *m)
{
    tick_motor = m;
    PORTD &= (uint8_t)~PINS_PORTD_MOTOR_MASK;
    PORTB &= (uint8_t)~PINS_PORTB_MOTOR_MASK;
    PORTC &= (uint8_t)~(PINS_PORTC_MOTOR_MASK | (1 << PINS_LED_BIT));
    DDRD |= PINS_PORTD_MOTOR_MASK;
    DDRB |= PINS_PORTB_MOTOR_MASK;
    DDRC |= PINS_PORTC_MOTOR_MASK;
    DDRC |= (uint8_t)(1 << PINS_LED_BIT);
    /* Timer1, CTC (mode 4), prescaler 64: 16 MHz / 64 / 250 = 1 kHz. */
    TCCR1A = 0;
    TCCR1B = (uint8_t)((1 << WGM12) | (1 << CS11) | (1 << CS10));
    OCR1A = (uint16_t)(F_CPU / 64UL / CONFIG_TICK_HZ - 1UL);
    TCNT1 = 0;
    TIMSK1 = (uint8_t)(1 << OCIE1A);
}

void motor_hw_led(uint8_t on)
{
    if (on) {
        PORTC |= (uint8_t)(1 << PINS_LED_BIT);
    } else {
        PORTC &= (uint8_t)~(1 << PINS_LED_BIT);
    }
}

ISR(TIMER1_COMPA_vect)
{
    if (tick_motor) {
        motor_tick(tick_motor);
    }
}
