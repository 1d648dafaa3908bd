/* motor.h: the motor timing logic, free of <avr/...> headers so it is unit-tested
 * on the host. It owns the state of the five motors (remaining ms, ms run,
 * direction), the latched ESTOP / FAULT state and the protocol watchdog,
 * and is advanced by motor_tick() once per 1 ms tick. The hardware side
 * (timer, pins, interrupt masking) is behind the three motor_port_*
 * functions, implemented by motor_avr.c on the chip and by the tests on the
 * host.
 *
 * Concurrency: motor_tick() runs in the timer interrupt, motor_estop() in
 * the UART receive interrupt; every other function is called from the main
 * loop and takes the port lock around its reads and writes. */
#ifndef MOTOR_H
#define MOTOR_H

#include <stdint.h>

#include "config.h"

/* Device state as STATUS reports it. */
typedef enum {
    MOTOR_IDLE = 0,
    MOTOR_MOVING = 1,
    MOTOR_ESTOP = 2,
    MOTOR_FAULT = 3
} motor_state_t;

/* Why a move ended (the last field of DONE). */
typedef enum {
    MOTOR_WHY_OK = 0,
    MOTOR_WHY_STOPPED = 1,
    MOTOR_WHY_WATCHDOG = 2,
    MOTOR_WHY_ESTOP = 3
} motor_why_t;

/* Result of motor_start(). */
typedef enum {
    MOTOR_START_OK = 0,
    MOTOR_START_BUSY = 1,
    MOTOR_START_ESTOP = 2,
    MOTOR_START_FAULT = 3
} motor_start_t;

/* Pending events, taken by the main loop with motor_take_events(). */
#define MOTOR_EV_DONE 0x01     /* a move ended: done_seq, done_ran, done_why */
#define MOTOR_EV_ESTOP 0x02    /* an emergency stop was taken */
#define MOTOR_EV_WATCHDOG 0x04 /* the protocol watchdog latched FAULT */

typedef struct {
    uint8_t flags;             /* MOTOR_EV_* */
    uint8_t done_seq;          /* seq of the MOVE that ended */
    int16_t done_ran[CONFIG_MOTORS]; /* signed ms each motor ran */
    motor_why_t done_why;
} motor_events_t;

typedef struct {
    volatile uint16_t now;                  /* tick counter, ms, wraps */
    volatile motor_state_t state;
    volatile uint8_t starting;              /* move accepted, pins go on at the next tick */
    volatile int16_t remaining[CONFIG_MOTORS]; /* signed ms still to run */
    volatile int16_t ran[CONFIG_MOTORS];    /* signed ms run by the current move */
    volatile int8_t drive[CONFIG_MOTORS];   /* -1, 0, +1: what the pins do now */
    volatile uint8_t move_seq;
    volatile uint16_t wd_ref;               /* tick of the last valid request's '\n' */
    volatile uint8_t ev_flags;
    volatile uint8_t ev_seq;
    volatile int16_t ev_ran[CONFIG_MOTORS];
    volatile motor_why_t ev_why;
} motor_t;

/* --- supplied by the port (motor_avr.c, or the host tests) --- */
/* Disable interrupts, returning what is needed to restore them. */
uint8_t motor_port_lock(void);
/* Restore the interrupt state saved by motor_port_lock(). */
void motor_port_unlock(uint8_t saved);
/* Drive the pins: drive[i] = +1 the motor's + pin high, -1 its - pin high,
 * 0 both low. Must switch pins off before it switches any on. */
void motor_port_apply(const volatile int8_t drive[CONFIG_MOTORS]);

/* --- the logic --- */
/* All motors off, IDLE, nothing pending. Applies the pins. */
void motor_init(motor_t *m);
/* One 1 ms tick (timer interrupt). */
void motor_tick(motor_t *m);
/* Emergency stop (any context, also the UART interrupt): pins off now,
 * latch ESTOP, end a running move with DONE ... ESTOP. */
void motor_estop(motor_t *m);
/* Start a move of ms[i] signed ms per motor for request seq. Caller has
 * checked abs(ms[i]) <= CONFIG_MAX_MOVE_MS. The pins go on at the next tick
 * and each motor runs exactly abs(ms[i]) ticks. */
motor_start_t motor_start(motor_t *m, const int16_t ms[CONFIG_MOTORS], uint8_t seq);
/* STOP: all off now; a running move ends with DONE ... STOPPED. */
void motor_stop(motor_t *m);
/* RESET: clear a latched ESTOP or FAULT; motors stay off. */
void motor_reset(motor_t *m);
/* At boot, after motor_init: take up a latch kept across the reset
 * (MOTOR_ESTOP or MOTOR_FAULT; anything else leaves the device IDLE). */
void motor_restore_latch(motor_t *m, motor_state_t latched);
/* A valid request arrived; its '\n' was received at tick eol_tick. */
void motor_kick(motor_t *m, uint16_t eol_tick);
/* Current tick counter (ms). */
uint16_t motor_now(motor_t *m);
/* STATUS: state and signed remaining ms per motor. */
motor_state_t motor_status(motor_t *m, int16_t remaining[CONFIG_MOTORS]);
/* Move pending events into ev and clear them; returns ev->flags. */
uint8_t motor_take_events(motor_t *m, motor_events_t *ev);

#endif
