/* main.c: the pickcell firmware for an ATmega328P driving the OWI arm's
 * five motors. Wires the subsystems together and runs the main loop:
 * received bytes go through proto_ (which executes requests on motor_),
 * pending motor events go out as protocol events, and the CPU idles
 * between interrupts. Starts with every motor off and sends BOOT. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

#include "config.h"
#include "motor.h"
#include "motor_avr.h"
#include "proto.h"
#include "uart.h"
#include "wdt.h"

static motor_t motor;
static proto_t proto;

/* Tick of each received '\n' not yet consumed by the main loop, so the
 * protocol watchdog counts from when a request really arrived. */
#define EOL_FIFO 8
static volatile uint16_t eol_ticks[EOL_FIFO];
static volatile uint8_t eol_head;
static volatile uint8_t eol_tail;

/* Inside the UART receive interrupt. */
static void rx_hook(uint8_t byte, uint8_t stored)
{
    if (byte == PROTO_ESTOP_BYTE) {
        motor_estop(&motor);
    } else if (byte == '\n' && stored) {
        uint8_t next = (uint8_t)((eol_head + 1) % EOL_FIFO);
        if (next != eol_tail) {
            eol_ticks[eol_head] = motor.now;
            eol_head = next;
        }
    }
}

static uint16_t pop_eol_tick(void)
{
    uint16_t t;
    uint8_t s = SREG;
    cli();
    if (eol_head != eol_tail) {
        t = eol_ticks[eol_tail];
        eol_tail = (uint8_t)((eol_tail + 1) % EOL_FIFO);
    } else {
        t = motor.now;
    }
    SREG = s;
    return t;
}

static void emit(void *ctx, const char *line, uint8_t len)
{
    (void)ctx;
    uart_write(line, len);
}

static void led(void *ctx, uint8_t on)
{
    (void)ctx;
    motor_hw_led(on);
#ifdef CONFIG_TEST_HANG_ON_LED
    /* Test build only (build/pickcell-hangtest.elf): LED 1 hangs the main
     * loop with interrupts on, so the emulator tests can watch the AVR
     * watchdog reset the chip. Never in the firmware that is flashed. */
    if (on) {
        for (;;) {
        }
    }
#endif
}

int main(void)
{
    motor_hw_init(&motor);
    motor_init(&motor);
    uart_init(rx_hook);
    proto_init(&proto, &motor, emit, led, 0);
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
    proto_boot(&proto);
    wdt_start();

    for (;;) {
        int16_t c;
        wdt_kick();
        while ((c = uart_getc()) >= 0) {
            uint16_t eol = (c == '\n') ? pop_eol_tick() : 0;
            proto_feed(&proto, (uint8_t)c, eol);
            proto_poll(&proto);
            wdt_kick();
        }
        proto_poll(&proto);
        /* Idle until the next interrupt (at the latest the 1 ms tick). */
        cli();
        if (uart_available() == 0 && motor.ev_flags == 0) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
