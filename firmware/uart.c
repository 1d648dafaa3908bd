/* uart.c: interrupt-driven UART0 (see uart.h). */
#include "uart.h"

#include <avr/interrupt.h>
#include <avr/io.h>

#include "config.h"

#define RX_MASK (CONFIG_RX_BUFFER - 1)
#define TX_MASK (CONFIG_TX_BUFFER - 1)

static volatile uint8_t rx_buf[CONFIG_RX_BUFFER];
static volatile uint8_t rx_head;
static volatile uint8_t rx_tail;
static volatile uint8_t tx_buf[CONFIG_TX_BUFFER];
static volatile uint8_t tx_head;
static volatile uint8_t tx_tail;
static uart_rx_hook_t rx_hook;

void uart_init(uart_rx_hook_t hook)
{
    /* Double speed: UBRR = F_CPU / (8 * baud) - 1, rounded (16 at 115200). */
    uint16_t ubrr = (uint16_t)((F_CPU + 4UL * CONFIG_BAUD) / (8UL * CONFIG_BAUD) - 1UL);
    rx_hook = hook;
    rx_head = rx_tail = 0;
    tx_head = tx_tail = 0;
    UBRR0H = (uint8_t)(ubrr >> 8);
    UBRR0L = (uint8_t)ubrr;
    UCSR0A = (uint8_t)(1 << U2X0);
    UCSR0C = (uint8_t)((1 << UCSZ01) | (1 << UCSZ00)); /* 8N1 */
    UCSR0B = (uint8_t)((1 << RXEN0) | (1 << TXEN0) | (1 << RXCIE0));
}

ISR(USART_RX_vect)
{
    uint8_t c = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) & RX_MASK);
    uint8_t stored = 0;
    if (next != rx_tail) {
        rx_buf[rx_head] = c;
        rx_head = next;
        stored = 1;
    }
    if (rx_hook) {
        rx_hook(c, stored);
    }
}

int16_t uart_getc(void)
{
    uint8_t c;
    if (rx_head == rx_tail) {
        return -1;
    }
    c = rx_buf[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1) & RX_MASK);
    return c;
}

uint8_t uart_available(void)
{
    return (uint8_t)((rx_head - rx_tail) & RX_MASK);
}

ISR(USART_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UCSR0B &= (uint8_t)~(1 << UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1) & TX_MASK);
}

void uart_write(const char *data, uint8_t len)
{
    uint8_t i;
    for (i = 0; i < len; i++) {
        uint8_t next = (uint8_t)((tx_head + 1) & TX_MASK);
        while (next == tx_tail) {
            /* Buffer full: the UDRE interrupt drains it. */
        }
        tx_buf[tx_head] = (uint8_t)data[i];
        tx_head = next;
        UCSR0B |= (uint8_t)(1 << UDRIE0);
    }
}
