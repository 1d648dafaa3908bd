/* test_motor.c: host unit tests of the motor timing logic (motor.c):
 * each motor is driven for exactly its commanded ticks in its commanded
 * direction, DONE reports what ran, STOP / e-stop / watchdog switch
 * everything off at once, and the latches refuse new moves until RESET. */
#include <stdio.h>
#include <string.h>

#include "motor.h"
#include "port_host.h"

int test_failures;

static motor_t m;

static void fresh(void)
{
    host_reset_pins();
    motor_init(&m);
}

static void tick(unsigned n)
{
    while (n--) {
        host_tick++;
        motor_tick(&m);
    }
}

/* Ticks motor i was driven in direction dir, from the change log. */
static long driven_ticks(uint8_t motor, int8_t dir)
{
    long total = 0;
    long on_at = -1;
    unsigned k;
    for (k = 0; k < host_nchanges; k++) {
        const host_change_t *c = &host_changes[k];
        if (c->motor != motor) {
            continue;
        }
        if (c->to == dir) {
            on_at = (long)c->tick;
        } else if (c->from == dir && on_at >= 0) {
            total += (long)c->tick - on_at;
            on_at = -1;
        }
    }
    return total;
}

static void all_pins_off(void)
{
    unsigned i;
    for (i = 0; i < CONFIG_MOTORS; i++) {
        CHECK_EQ(host_pins[i], 0);
    }
}

static void test_starts_off(void)
{
    int16_t rem[CONFIG_MOTORS];
    motor_events_t ev;
    fresh();
    all_pins_off();
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    tick(10);
    all_pins_off();
    CHECK_EQ(motor_take_events(&m, &ev), 0);
}

static void test_move_runs_commanded_ticks(void)
{
    const int16_t ms[CONFIG_MOTORS] = {30, -20, 0, 7, -1};
    int16_t rem[CONFIG_MOTORS];
    motor_events_t ev;
    unsigned i;
    fresh();
    motor_kick(&m, motor_now(&m));
    CHECK_EQ(motor_start(&m, ms, 17), MOTOR_START_OK);
    /* Nothing moves before the next tick boundary. */
    all_pins_off();
    CHECK_EQ(motor_status(&m, rem), MOTOR_MOVING);
    for (i = 0; i < CONFIG_MOTORS; i++) {
        CHECK_EQ(rem[i], ms[i]);
    }
    tick(1);
    CHECK_EQ(host_pins[0], 1);
    CHECK_EQ(host_pins[1], -1);
    CHECK_EQ(host_pins[2], 0);
    CHECK_EQ(host_pins[3], 1);
    CHECK_EQ(host_pins[4], -1);
    tick(10);
    CHECK_EQ(motor_status(&m, rem), MOTOR_MOVING);
    CHECK_EQ(rem[0], 20);
    CHECK_EQ(rem[1], -10);
    CHECK_EQ(rem[3], 0);
    CHECK_EQ(motor_start(&m, ms, 18), MOTOR_START_BUSY);
    CHECK_EQ(motor_take_events(&m, &ev), 0);
    tick(20);
    all_pins_off();
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    CHECK_EQ(motor_take_events(&m, &ev), MOTOR_EV_DONE);
    CHECK_EQ(ev.done_seq, 17);
    CHECK_EQ(ev.done_why, MOTOR_WHY_OK);
    for (i = 0; i < CONFIG_MOTORS; i++) {
        CHECK_EQ(ev.done_ran[i], ms[i]);
    }
    CHECK_EQ(driven_ticks(0, 1), 30);
    CHECK_EQ(driven_ticks(0, -1), 0);
    CHECK_EQ(driven_ticks(1, -1), 20);
    CHECK_EQ(driven_ticks(1, 1), 0);
    CHECK_EQ(driven_ticks(2, 1) + driven_ticks(2, -1), 0);
    CHECK_EQ(driven_ticks(3, 1), 7);
    CHECK_EQ(driven_ticks(4, -1), 1);
    /* Events are taken once. */
    CHECK_EQ(motor_take_events(&m, &ev), 0);
    CHECK_EQ(host_locked, 0);
}

static void test_zero_move_ends_at_next_tick(void)
{
    const int16_t zero[CONFIG_MOTORS] = {0, 0, 0, 0, 0};
    motor_events_t ev;
    fresh();
    CHECK_EQ(motor_start(&m, zero, 3), MOTOR_START_OK);
    tick(1);
    CHECK_EQ(motor_take_events(&m, &ev), MOTOR_EV_DONE);
    CHECK_EQ(ev.done_seq, 3);
    CHECK_EQ(ev.done_why, MOTOR_WHY_OK);
    CHECK_EQ(host_nchanges, 0);
}

static void test_longest_move(void)
{
    const int16_t ms[CONFIG_MOTORS] = {CONFIG_MAX_MOVE_MS, 0, 0, 0, -CONFIG_MAX_MOVE_MS};
    motor_events_t ev;
    unsigned t;
    fresh();
    motor_kick(&m, motor_now(&m));
    CHECK_EQ(motor_start(&m, ms, 1), MOTOR_START_OK);
    for (t = 0; t < CONFIG_MAX_MOVE_MS + 1; t++) {
        if (t % 100 == 0) {
            motor_kick(&m, motor_now(&m)); /* the host's PINGs */
        }
        tick(1);
    }
    CHECK_EQ(motor_take_events(&m, &ev), MOTOR_EV_DONE);
    CHECK_EQ(ev.done_ran[0], CONFIG_MAX_MOVE_MS);
    CHECK_EQ(ev.done_ran[4], -CONFIG_MAX_MOVE_MS);
    CHECK_EQ(driven_ticks(0, 1), CONFIG_MAX_MOVE_MS);
    CHECK_EQ(driven_ticks(4, -1), CONFIG_MAX_MOVE_MS);
}

static void test_stop(void)
{
    const int16_t ms[CONFIG_MOTORS] = {100, 0, -50, 0, 0};
    motor_events_t ev;
    int16_t rem[CONFIG_MOTORS];
    fresh();
    motor_kick(&m, motor_now(&m));
    motor_start(&m, ms, 9);
    tick(1 + 40);
    motor_stop(&m);
    all_pins_off();
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    CHECK_EQ(rem[0], 0);
    CHECK_EQ(motor_take_events(&m, &ev), MOTOR_EV_DONE);
    CHECK_EQ(ev.done_why, MOTOR_WHY_STOPPED);
    CHECK_EQ(ev.done_ran[0], 40);
    CHECK_EQ(ev.done_ran[2], -40);
    /* STOP when idle: nothing to report. */
    motor_stop(&m);
    CHECK_EQ(motor_take_events(&m, &ev), 0);
    /* A new move is accepted after a STOP. */
    CHECK_EQ(motor_start(&m, ms, 10), MOTOR_START_OK);
}

static void test_estop_latches(void)
{
    const int16_t ms[CONFIG_MOTORS] = {0, 300, 0, 0, 5};
    motor_events_t ev;
    int16_t rem[CONFIG_MOTORS];
    fresh();
    motor_kick(&m, motor_now(&m));
    motor_start(&m, ms, 255);
    tick(1 + 3);
    motor_estop(&m);
    all_pins_off();
    CHECK_EQ(motor_status(&m, rem), MOTOR_ESTOP);
    CHECK_EQ(motor_take_events(&m, &ev), MOTOR_EV_DONE | MOTOR_EV_ESTOP);
    CHECK_EQ(ev.done_seq, 255);
    CHECK_EQ(ev.done_why, MOTOR_WHY_ESTOP);
    CHECK_EQ(ev.done_ran[1], 3);
    CHECK_EQ(ev.done_ran[4], 3);
    tick(50);
    all_pins_off();
    CHECK_EQ(motor_start(&m, ms, 1), MOTOR_START_ESTOP);
    tick(5);
    all_pins_off();
    /* An e-stop while idle latches too, and reports no DONE. */
    motor_reset(&m);
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    motor_estop(&m);
    CHECK_EQ(motor_take_events(&m, &ev), MOTOR_EV_ESTOP);
    motor_reset(&m);
    all_pins_off();
    CHECK_EQ(motor_start(&m, ms, 2), MOTOR_START_OK);
}

static void test_watchdog(void)
{
    const int16_t ms[CONFIG_MOTORS] = {2000, 0, 0, -2000, 0};
    motor_events_t ev;
    int16_t rem[CONFIG_MOTORS];
    uint16_t eol;
    unsigned k;
    long off_tick = -1;
    fresh();
    /* The request's '\n' came in during tick 0; it is handled later. */
    eol = motor_now(&m);
    tick(0);
    motor_kick(&m, eol);
    motor_start(&m, ms, 0);
    tick(CONFIG_WATCHDOG_MS);
    CHECK_EQ(motor_status(&m, rem), MOTOR_MOVING);
    CHECK_EQ(host_pins[0], 1);
    tick(1);
    all_pins_off();
    CHECK_EQ(motor_status(&m, rem), MOTOR_FAULT);
    CHECK_EQ(motor_take_events(&m, &ev), MOTOR_EV_DONE | MOTOR_EV_WATCHDOG);
    CHECK_EQ(ev.done_why, MOTOR_WHY_WATCHDOG);
    for (k = 0; k < host_nchanges; k++) {
        if (host_changes[k].motor == 0 && host_changes[k].to == 0) {
            off_tick = (long)host_changes[k].tick;
        }
    }
    /* Off at the first tick more than watchdog_ms after the '\n'. */
    CHECK_EQ(off_tick, CONFIG_WATCHDOG_MS + 1);
    CHECK_EQ(driven_ticks(0, 1), ev.done_ran[0]);
    CHECK_EQ(driven_ticks(3, -1), -ev.done_ran[3]);
    CHECK_EQ(motor_start(&m, ms, 1), MOTOR_START_FAULT);
    motor_reset(&m);
    CHECK_EQ(motor_status(&m, rem), MOTOR_IDLE);
    all_pins_off();
}

static void test_watchdog_kept_alive_and_wraps(void)
{
    const int16_t ms[CONFIG_MOTORS] = {1500, 0, 0, 0, 0};
    motor_events_t ev;
    unsigned t;
    fresh();
    /* Start near the wrap of the 16-bit tick counter. */
    m.now = 65000;
    motor_kick(&m, motor_now(&m));
    motor_start(&m, ms, 5);
    for (t = 0; t < 1501; t++) {
        if (t % 166 == 0) {
            motor_kick(&m, motor_now(&m));
        }
        tick(1);
    }
    CHECK_EQ(motor_take_events(&m, &ev), MOTOR_EV_DONE);
    CHECK_EQ(ev.done_why, MOTOR_WHY_OK);
    CHECK_EQ(ev.done_ran[0], 1500);
}

int main(void)
{
    test_starts_off();
    test_move_runs_commanded_ticks();
    test_zero_move_ends_at_next_tick();
    test_longest_move();
    test_stop();
    test_estop_latches();
    test_watchdog();
    test_watchdog_kept_alive_and_wraps();
    if (test_failures) {
        fprintf(stderr, "test_motor: %d checks failed\n", test_failures);
        return 1;
    }
    printf("test_motor: all checks passed\n");
    return 0;
}
