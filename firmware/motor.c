/* motor.c: motor timing logic (see motor.h). No <avr/...> headers: the same code
 * runs in the timer interrupt on the chip and in the host unit tests. */
#include "motor.h"

static void all_off(motor_t *m)
{
    uint8_t i;
    for (i = 0; i < CONFIG_MOTORS; i++) {
        m->drive[i] = 0;
    }
    motor_port_apply(m->drive);
}

/* End the running move (pins already off): queue DONE. Lock held. */
static void end_move(motor_t *m, motor_why_t why)
{
    uint8_t i;
    for (i = 0; i < CONFIG_MOTORS; i++) {
        m->ev_ran[i] = m->ran[i];
        m->remaining[i] = 0;
    }
    m->ev_seq = m->move_seq;
    m->ev_why = why;
    m->ev_flags |= MOTOR_EV_DONE;
    m->starting = 0;
}

void motor_init(motor_t *m)
{
    uint8_t i;
    m->now = 0;
    m->state = MOTOR_IDLE;
    m->starting = 0;
    m->move_seq = 0;
    m->wd_ref = 0;
    m->ev_flags = 0;
    m->ev_seq = 0;
    m->ev_why = MOTOR_WHY_OK;
    for (i = 0; i < CONFIG_MOTORS; i++) {
        m->remaining[i] = 0;
        m->ran[i] = 0;
        m->ev_ran[i] = 0;
    }
    all_off(m);
}

void motor_tick(motor_t *m)
{
    uint8_t i;
    uint8_t changed = 0;
    uint8_t running = 0;

    m->now++;
    if (m->state != MOTOR_MOVING) {
        return;
    }
    if (m->starting) {
        /* The tick boundary at which the move begins: pins on. */
        m->starting = 0;
        for (i = 0; i < CONFIG_MOTORS; i++) {
            int16_t r = m->remaining[i];
            m->drive[i] = (int8_t)(r > 0 ? 1 : (r < 0 ? -1 : 0));
            if (r != 0) {
                running = 1;
            }
        }
        motor_port_apply(m->drive);
    } else {
        /* One more ms has run for every motor that is on. */
        for (i = 0; i < CONFIG_MOTORS; i++) {
            int16_t r = m->remaining[i];
            if (r > 0) {
                r--;
                m->ran[i]++;
            } else if (r < 0) {
                r++;
                m->ran[i]--;
            }
            m->remaining[i] = r;
            if (r == 0 && m->drive[i] != 0) {
                m->drive[i] = 0;
                changed = 1;
            }
            if (r != 0) {
                running = 1;
            }
        }
        if (changed) {
            motor_port_apply(m->drive);
        }
    }
    if (!running) {
        m->state = MOTOR_IDLE;
        end_move(m, MOTOR_WHY_OK);
    } else if ((uint16_t)(m->now - m->wd_ref) > CONFIG_WATCHDOG_MS) {
        /* No valid request for more than watchdog_ms since the '\n' of
         * the last one: stop everything and latch FAULT. */
        all_off(m);
        m->state = MOTOR_FAULT;
        m->ev_flags |= MOTOR_EV_WATCHDOG;
        end_move(m, MOTOR_WHY_WATCHDOG);
    }
}

void motor_estop(motor_t *m)
{
    uint8_t s = motor_port_lock();
    all_off(m);
    if (m->state == MOTOR_MOVING) {
        end_move(m, MOTOR_WHY_ESTOP);
    }
    m->state = MOTOR_ESTOP;
    m->ev_flags |= MOTOR_EV_ESTOP;
    motor_port_unlock(s);
}

motor_start_t motor_start(motor_t *m, const int16_t ms[CONFIG_MOTORS], uint8_t seq)
{
    uint8_t i;
    motor_start_t result = MOTOR_START_OK;
    uint8_t s = motor_port_lock();
    if (m->state == MOTOR_ESTOP) {
        result = MOTOR_START_ESTOP;
    } else if (m->state == MOTOR_FAULT) {
        result = MOTOR_START_FAULT;
    } else if (m->state == MOTOR_MOVING) {
        result = MOTOR_START_BUSY;
    } else {
        for (i = 0; i < CONFIG_MOTORS; i++) {
            m->remaining[i] = ms[i];
            m->ran[i] = 0;
        }
        m->move_seq = seq;
        m->starting = 1;
        m->state = MOTOR_MOVING;
    }
    motor_port_unlock(s);
    return result;
}

void motor_stop(motor_t *m)
{
    uint8_t s = motor_port_lock();
    all_off(m);
    if (m->state == MOTOR_MOVING) {
        m->state = MOTOR_IDLE;
        end_move(m, MOTOR_WHY_STOPPED);
    }
    motor_port_unlock(s);
}

void motor_reset(motor_t *m)
{
    uint8_t s = motor_port_lock();
    if (m->state == MOTOR_ESTOP || m->state == MOTOR_FAULT) {
        all_off(m);
        m->state = MOTOR_IDLE;
    }
    motor_port_unlock(s);
}

void motor_restore_latch(motor_t *m, motor_state_t latched)
{
    uint8_t s;
    if (latched != MOTOR_ESTOP && latched != MOTOR_FAULT) {
        return;
    }
    s = motor_port_lock();
    all_off(m);
    if (m->state != MOTOR_MOVING) {
        m->state = latched;
    }
    motor_port_unlock(s);
}

void motor_kick(motor_t *m, uint16_t eol_tick)
{
    uint8_t s = motor_port_lock();
    m->wd_ref = eol_tick;
    motor_port_unlock(s);
}

uint16_t motor_now(motor_t *m)
{
    uint8_t s = motor_port_lock();
    uint16_t now = m->now;
    motor_port_unlock(s);
    return now;
}

motor_state_t motor_status(motor_t *m, int16_t remaining[CONFIG_MOTORS])
{
    uint8_t i;
    motor_state_t st;
    uint8_t s = motor_port_lock();
    st = m->state;
    for (i = 0; i < CONFIG_MOTORS; i++) {
        remaining[i] = m->remaining[i];
    }
    motor_port_unlock(s);
    return st;
}

uint8_t motor_take_events(motor_t *m, motor_events_t *ev)
{
    uint8_t i;
    uint8_t s = motor_port_lock();
    ev->flags = m->ev_flags;
    ev->done_seq = m->ev_seq;
    ev->done_why = m->ev_why;
    for (i = 0; i < CONFIG_MOTORS; i++) {
        ev->done_ran[i] = m->ev_ran[i];
    }
    m->ev_flags = 0;
    motor_port_unlock(s);
    return ev->flags;
}
