/* port_host.h: the host stand-in for the motor pins (see port_host.c). */
#ifndef PORT_HOST_H
#define PORT_HOST_H

#include <stdint.h>

#include "motor.h"

#define HOST_MAX_CHANGES 256

typedef struct {
    uint32_t tick;
    uint8_t motor;
    int8_t from;
    int8_t to;
} host_change_t;

extern int8_t host_pins[CONFIG_MOTORS];
extern uint32_t host_tick;
extern host_change_t host_changes[HOST_MAX_CHANGES];
extern unsigned host_nchanges;
extern unsigned host_locked;

void host_reset_pins(void);

/* The latch byte's "EEPROM" (latch_port_read / latch_port_write): kept by
 * host_reset_pins(), so a test can reset the device and see what survives. */
extern uint8_t host_eeprom;
extern unsigned host_eeprom_writes;
/* An erased EEPROM (0xFF), no writes counted. */
void host_eeprom_erase(void);

/* Minimal test reporting. */
extern int test_failures;
#define CHECK(cond)                                                                                 \
    do {                                                                                            \
        if (!(cond)) {                                                                              \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #cond);              \
            test_failures++;                                                                        \
        }                                                                                           \
    } while (0)
#define CHECK_EQ(a, b)                                                                              \
    do {                                                                                            \
        long long a_ = (long long)(a), b_ = (long long)(b);                                         \
        if (a_ != b_) {                                                                             \
            fprintf(stderr, "%s:%d: %s == %lld, expected %s == %lld\n", __FILE__, __LINE__, #a, a_, \
                    #b, b_);                                                                        \
            test_failures++;                                                                        \
        }                                                                                           \
    } while (0)

#endif
