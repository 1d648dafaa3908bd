/* latch.c: encoding of the latch kept across resets (see latch.h). */
#include "latch.h"

motor_state_t latch_decode(uint8_t byte)
{
    if (byte == LATCH_NONE) {
        return MOTOR_IDLE;
    }
    if (byte == LATCH_ESTOP) {
        return MOTOR_ESTOP;
    }
    return MOTOR_FAULT;
}

uint8_t latch_encode(motor_state_t st)
{
    if (st == MOTOR_ESTOP) {
        return LATCH_ESTOP;
    }
    if (st == MOTOR_FAULT) {
        return LATCH_FAULT;
    }
    return LATCH_NONE;
}
