/* uart.h: UART0 of the ATmega328P, interrupt driven both ways (GRBL's
 * serial_). The receive interrupt stores bytes in a ring buffer and hands
 * each byte to a hook first, so the 0x18 emergency stop is acted on inside
 * the interrupt, before the main loop ever sees it. AVR only. */
#ifndef UART_H
#define UART_H

#include <stdint.h>

/* Called inside the receive interrupt for every byte; stored is 1 when the
 * byte went into the ring buffer (0: buffer full, byte lost). */
typedef void (*uart_rx_hook_t)(uint8_t byte, uint8_t stored);

void uart_init(uart_rx_hook_t hook);
/* Next received byte, or -1 when none is waiting. */
int16_t uart_getc(void);
/* Bytes waiting in the receive buffer. */
uint8_t uart_available(void);
/* Queue bytes for sending; waits while the transmit buffer is full. */
void uart_write(const char *data, uint8_t len);

#endif
