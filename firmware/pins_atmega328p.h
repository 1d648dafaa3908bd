/* pins_atmega328p.h: the only place that names the ATmega328P's pins
 * (GRBL's cpu_map). Each motor has two direction inputs of an H-bridge
 * channel (L293D / L298N IN1, IN2; the channel's enable tied high):
 * the "+" pin high runs the motor in the protocol's + direction
 * (base counter-clockwise seen from above, shoulder/elbow/wrist raise,
 * gripper opens), the "-" pin high runs it the other way, both low = off.
 *
 *   motor     + pin        - pin        Arduino Uno
 *   base      PC1          PC2          A1 / A2
 *   shoulder  PD4          PD5          D4 / D5
 *   elbow     PD6          PD7          D6 / D7
 *   wrist     PB0          PB1          D8 / D9
 *   gripper   PB2          PB3          D10 / D11
 *   arm LED   PC0                       A0 (through a transistor)
 *   UART0     PD0 RXD, PD1 TXD          D0 / D1 (USB serial)
 *
 * PD2 / PD3 (INT0 / INT1) are left free: simavr polls a "low level"
 * external-interrupt pin every cycle, which would slow the emulation, and
 * a spare interrupt pin is handy for a future e-stop button. *
 * The table is repeated in firmware/README.md and used by the simavr
 * harness (firmware/sim/) to name the pins in its log. */
#ifndef PINS_ATMEGA328P_H
#define PINS_ATMEGA328P_H

/* Port letter and bit of every motor pin, index = motor (0 base .. 4 gripper). */
#define PINS_MOTOR_PORTS "CDDBB"
#define PINS_MOTOR_PLUS_BITS {1, 4, 6, 0, 2}
#define PINS_MOTOR_MINUS_BITS {2, 5, 7, 1, 3}

/* Masks per port, for the data-direction set-up and the "all off" write. */
#define PINS_PORTD_MOTOR_MASK 0xF0 /* PD4..PD7 */
#define PINS_PORTB_MOTOR_MASK 0x0F /* PB0..PB3 */
#define PINS_PORTC_MOTOR_MASK 0x06 /* PC1..PC2 */

#define PINS_LED_PORT 'C'
#define PINS_LED_BIT 0

#endif
